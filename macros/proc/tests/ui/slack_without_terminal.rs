use smooth_mpc_control::qp_layout;

qp_layout! { name = Q, nx = 5, nu = 3, horizon = 30, terminal = none, terminal_slack = true }

fn main() {}
