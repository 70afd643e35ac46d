use smooth_mpc_control::qp_layout;

qp_layout! { name = Q, nx = 5, nx = 6, nu = 3, horizon = 30 }

fn main() {}
