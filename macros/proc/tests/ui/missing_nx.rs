use smooth_mpc_control::qp_layout;

qp_layout! { name = Q, nu = 3, horizon = 30 }

fn main() {}
