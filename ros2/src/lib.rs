//! The controller as a ROS 2 node (`smpc ros2`), in pure Rust: `ros2-client` over RustDDS
//! speaks ROS 2's DDS wire protocol and type names, so no ROS 2 install is needed to build
//! or run it.
//!
//! **Topics** (node `smpc`, no namespace; `--namespace NS` puts every relative name under
//! it; DDS names get ROS 2's `rt` prefix):
//!
//! | topic | DDS name | type | direction |
//! |---|---|---|---|
//! | `~/state` | `rt/smpc/state` | `std_msgs/msg/Float64MultiArray` | in: the full state, in the model's state order (`--state-topic state`, default) |
//! | `joint_states` | `rt/joint_states` | `sensor_msgs/msg/JointState` | in: `--state-topic joint_states` (below) |
//! | `~/command` | `rt/smpc/command` | `std_msgs/msg/Float64MultiArray` | out: the input, in the model's input order (what ros2_control's forward command controllers take) |
//! | `~/goal` | `rt/smpc/goal` | `sensor_msgs/msg/JointState` | in: a goal over state names (`name`, `position`), as `--goal` |
//! | `~/target` | `rt/smpc/target` | `geometry_msgs/msg/PointStamped` | in: the endpoint's target (x, y; z for a 3-D endpoint), as `--target` |
//! | `~/parameters` | `rt/smpc/parameters` | `sensor_msgs/msg/JointState` | in: online parameters by name (no built-in model declares any yet: refused, with a diagnostic) |
//! | `~/plan` | `rt/smpc/plan` | `nav_msgs/msg/Path` | out: the endpoint along the controller's plan |
//! | `~/predicted_set` | `rt/smpc/predicted_set` | `visualization_msgs/msg/Marker` | out: the predicted set's endpoint ball (a sphere) |
//! | `diagnostics` | `rt/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | out: solve time, fallbacks, misses, lost and refused states, the guarantee |
//!
//! Every topic is on ROS 2's default QoS: reliable, volatile, keep-last 10 (`ros2-client`'s
//! own subscription default is best-effort keep-last 1; a reliable publisher still matches
//! it, but a best-effort publisher does not match our reliable subscription, and DDS does not
//! say so: a QoS mismatch is silent. RustDDS logs it at `warn` through the `log` crate; the
//! node prints those warnings to stderr). Publishers never wait: a full send window drops
//! the message (counted), so the control loop never blocks on a publisher.
//!
//! **One state message is one sample**: the node answers each with one command
//! ([`smooth_mpc_control::scheduler::SchedulerSettings::paced_by_plant`]); the smooth
//! controller's answer was computed ahead, so the answer is the feedback law alone.
//!
//! **Safety** (as the UDP link's): no valid state for `--state-timeout` (3 sample periods by
//! default) → the model's safe input on `~/command` and a diagnostic at ERROR, again at
//! each further timeout while the plant stays silent; a state that is not finite or lies
//! outside the state box is refused (the model's prediction stands in, counted); a state of
//! the wrong length, a JointState without one of the model's joints, or one whose stamp is
//! older than the timeout (a stale message) is dropped and counted, with a diagnostic at
//! WARN; a goal outside the box or unreachable is refused with a diagnostic and the old goal
//! kept. Authentication is what DDS Security would give; this node does not claim it: run
//! it on a trusted network.

pub mod msg;
mod node;
mod state;
mod tools;

pub use node::{Ros2Goals, Ros2Node, Ros2Plant, Ros2Settings, StateTopic, dds_name};
pub use state::{JointError, JointMap};

/// Prints the DDS stack's warnings and errors (`log` records at `warn` and above: a QoS
/// that does not match, a message that does not decode) to stderr, the first time it is
/// called; later calls, or another logger already set, leave things as they are.
pub fn log_warnings() {
    struct Stderr;
    impl log::Log for Stderr {
        fn enabled(&self, m: &log::Metadata<'_>) -> bool {
            m.level() <= log::Level::Warn
        }
        fn log(&self, r: &log::Record<'_>) {
            if self.enabled(r.metadata()) {
                eprintln!(
                    "{} {}: {}",
                    r.level().as_str().to_lowercase(),
                    r.target(),
                    r.args()
                );
            }
        }
        fn flush(&self) {}
    }
    static LOGGER: Stderr = Stderr;
    if log::set_logger(&LOGGER).is_ok() {
        log::set_max_level(log::LevelFilter::Warn);
    }
}

/// Why the node could not start.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// A node, topic, namespace name that ROS 2 does not allow.
    #[error("ROS 2 name `{name}`: {why}")]
    Name {
        /// The name.
        name: String,
        /// Why not.
        why: String,
    },
    /// Joint names that do not fit the model.
    #[error("--joint-names: {0}")]
    Joints(String),
    /// The DDS stack refused.
    #[error("DDS: {0}")]
    Dds(String),
}
