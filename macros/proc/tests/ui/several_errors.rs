use smooth_mpc_runtime::qp_layout;

qp_layout! { name = Q, nx = 0, nu = 3, horizon = 30, m = 40, colour = red }

fn main() {}
