"""Parameters of the ROS 2 bridge (`srs bridge ros2`), recordings and replay: the ``[bridge]`` section.

    srs config --section bridge
    srs bridge ros2 --set bridge.cmd_vel_stamped=true --set bridge.laser_x=0.12
"""

from __future__ import annotations

from common.contract.config import Param, declare

from services.bridge.poses import POSE_SOURCES
from services.bridge.ros2 import DISTROS

BRIDGE = declare("bridge", [
    Param("ros_distro", "jazzy", "", DISTROS, "the robot's ROS 2 distribution (type hashes; humble has none)"),
    Param("domain_id", 0, "", (0, 232), "ROS_DOMAIN_ID of the robot's ROS graph"),
    Param("node_name", "srs_bridge", "", None, "the ROS node name our endpoints appear under (ros2 node list)"),
    Param("node_namespace", "/", "", None, "the ROS namespace of that node"),
    # in
    Param("scan_topic", "/scan", "", None, "sensor_msgs/LaserScan in"),
    Param("odom_topic", "/odom", "", None, "nav_msgs/Odometry in"),
    Param("pose_source", "amcl", "", POSE_SOURCES,
          "robot pose in the map: amcl (PoseWithCovarianceStamped + odom), tf (map->odom->base), odom (no localiser)"),
    Param("amcl_topic", "/amcl_pose", "", None, "geometry_msgs/PoseWithCovarianceStamped in (pose_source=amcl)"),
    Param("tf_topic", "/tf", "", None, "tf2_msgs/TFMessage in (pose_source=tf)"),
    Param("map_frame", "map", "", None, "the localiser's fixed frame"),
    Param("odom_frame", "odom", "", None, "the odometry frame"),
    Param("base_frame", "base_link", "", None, "the robot base frame"),
    Param("laser_x", 0.0, "m", (-5.0, 5.0), "laser mounting pose on the base (base_link -> laser): x"),
    Param("laser_y", 0.0, "m", (-5.0, 5.0), "laser mounting pose on the base: y"),
    Param("laser_theta", 0.0, "rad", (-3.1416, 3.1416), "laser mounting pose on the base: yaw"),
    Param("pose_horizon", 5.0, "s", (0.5, 120.0), "history kept to interpolate the pose at scan stamps"),
    Param("pose_max_extrapolation", 0.5, "s", (0.0, 5.0), "how far past the newest odometry a pose may be held"),
    Param("sensor_reliability", "best_effort", "", ("best_effort", "reliable"), "QoS we advertise for scan/odom/pose"),
    # out
    Param("cmd_vel_topic", "/cmd_vel", "", None, "velocity command out"),
    Param("cmd_vel_stamped", False, "", None, "send TwistStamped instead of Twist (Jazzy's ros2_control wants it)"),
    Param("path_topic", "/srs/plan", "", None, "nav_msgs/Path out (the selected plan); empty: off"),
    Param("people_topic", "/srs/people", "", None, "visualization_msgs/MarkerArray out (tracked people); empty: off"),
    Param("qos_depth", 10, "", (1, 1000), "history depth we advertise"),
    # safety (DESIGN.md: only fresh commands reach the wheels)
    Param("cmd_timeout", 0.2, "s", (0.05, 1.0), "a planner command older than this is not forwarded"),
    Param("commander", "planner", "", None,
          "service whose liveliness token the bridge watches: when it vanishes (the process died) the base gets zero "
          "Twists at once and commands are not forwarded until the token is back ('' = watch nobody)"),
    Param("cmd_rate_hz", 20.0, "Hz", (5.0, 100.0),
          "rate cmd_vel is re-sent while fresh (and the staleness check runs): stop within timeout + 1/rate"),
    Param("max_v", 0.7, "m/s", (0.0, 5.0), "commands are clamped to this forward speed (the paper's Pioneer: 0.7)"),
    Param("max_w", 1.5, "rad/s", (0.0, 10.0), "commands are clamped to this turn rate"),
    Param("zero_repeats", 3, "", (1, 50), "zero Twists sent on each stop (a lost sample must not leave the base moving)"),
    Param("silent_input_hint", 5.0, "s", (0.5, 600.0), "an input with no sample this long after start gets a hint in the log"),
    Param("router_check_hz", 5.0, "Hz", (0.5, 50.0), "how often the link to the Zenoh router is checked"),
])
