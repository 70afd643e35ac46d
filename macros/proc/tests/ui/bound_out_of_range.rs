use smooth_mpc_control::qp_layout;

qp_layout! { name = Q, nx = 5, nu = 3, horizon = 30, state_bounds = [2, 5] }

fn main() {}
