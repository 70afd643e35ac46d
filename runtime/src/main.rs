//! `smpc`: the smooth-mpc command line ([`smooth_mpc_runtime::cli`], one module per command),
//! and `smpc ros2` ([`ros2_node`], with the default feature `ros2`), which lives in the
//! binary alone so that the library, the Python package and the test binaries link no DDS
//! stack.

use std::process::ExitCode;

use clap::Parser as _;
use smooth_mpc_runtime::cli::{Cli, Cmd, run};

#[cfg(feature = "ros2")]
mod ros2_node;

/// `smpc`: the library's commands, and `ros2`.
#[derive(clap::Parser, Debug)]
#[command(name = "smpc", version, about = "Robust tube-based smooth MPC")]
struct Smpc {
    #[command(subcommand)]
    cmd: Command,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    #[command(flatten)]
    Lib(Cmd),
    /// The controller as a ROS 2 node: state in on `~/state` (or `joint_states`), command
    /// out on `~/command`, goals on `~/goal` and `~/target`, the plan, the predicted set and
    /// diagnostics; one command per state message. The files of `run` when it ends.
    #[cfg(feature = "ros2")]
    Ros2(ros2_node::Ros2Args),
}

fn main() -> ExitCode {
    let result = match Smpc::parse().cmd {
        Command::Lib(cmd) => run(&Cli { cmd }),
        #[cfg(feature = "ros2")]
        Command::Ros2(a) => ros2_node::main(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
