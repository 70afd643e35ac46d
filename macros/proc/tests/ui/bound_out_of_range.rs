use smooth_mpc_runtime::qp_layout;

qp_layout! { name = Q, nx = 5, nu = 3, horizon = 30, m = 4, state_bounds = [2, 5] }

fn main() {}
