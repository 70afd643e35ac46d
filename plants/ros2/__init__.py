"""A plant on ROS 2's topics written against Eclipse Cyclone DDS (the `cyclonedds`
package), not the Rust DDS stack of `smpc ros2`: the independent peer its tests close the
loop with (`python -m plants.ros2`)."""
