"""The ROS message types and topics that replay reads and writes."""

from __future__ import annotations

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"

#: Where the policy's commands go in the output bag.
POLICY_TOPICS = {
    "cmd_vel": "/mapless/cmd_vel",  # geometry_msgs/Twist
    "wheels": "/mapless/wheel_velocities",  # std_msgs/Float64MultiArray [left, right] rad/s
    "status": "/mapless/status",  # std_msgs/String, JSON {state, fault, detail}
    "sectors": "/mapless/sectors",  # visualization_msgs/MarkerArray (--markers, the default)
}

#: Transform topics copied into the output bag when the recording has them.
TF_TOPICS = ("/tf", "/tf_static")
