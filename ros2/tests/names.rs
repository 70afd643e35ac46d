//! ROS 2's topic-name mapping onto DDS, as the node names its topics.

use smooth_mpc_ros2::dds_name;

#[test]
fn private_relative_and_absolute_names_map_as_ros2_does() {
    assert_eq!(dds_name("/", "smpc", "~/state"), "rt/smpc/state");
    assert_eq!(dds_name("/", "smpc", "~/command"), "rt/smpc/command");
    assert_eq!(dds_name("/", "smpc", "joint_states"), "rt/joint_states");
    assert_eq!(dds_name("/", "smpc", "diagnostics"), "rt/diagnostics");
    assert_eq!(dds_name("/robot1", "smpc", "~/goal"), "rt/robot1/smpc/goal");
    assert_eq!(
        dds_name("/robot1/", "mpc", "joint_states"),
        "rt/robot1/joint_states"
    );
    assert_eq!(dds_name("/robot1", "smpc", "/tf"), "rt/tf");
}
