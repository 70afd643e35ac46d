use smooth_mpc_control::qp_layout;

qp_layout! { name = Q, nx = 0, nu = 3, horizon = 0, colour = red }

fn main() {}
