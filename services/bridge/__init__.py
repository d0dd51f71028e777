"""The real-robot path: ROS 2 over rmw_zenoh (`srs bridge ros2`), the map without a simulator
(`srs map serve`), and recordings (`srs record`, `srs replay`). See docs/real_robot.md."""
