# mapless node on a TurtleBot3 Waffle Pi (ROS 2 Jazzy, turtlebot3_bringup robot.launch.py).
#   mapless node --model policy.onnx --params turtlebot3_waffle_pi
#   mapless node --model policy.onnx --ros-args --params-file params/turtlebot3_waffle_pi.yaml
# "/**:" applies to the node in any namespace (fleets: -r __ns:=/robot1).
/**:
  ros__parameters:
    robot_profile: turtlebot3_waffle_pi
    # LDS-01 (LDS-02 on newer units): 360 beams, 0..2π, 5 Hz, in base_scan, facing forward
    scan_frame: base_scan
    mount_yaw: 0.0
    max_range: 3.5
    control_period: 0.2
    goal_distance_scale: 5.0
    goal_tolerance: 0.2
    # 2.5 scan periods at 5 Hz; odometry comes at 30 Hz from turtlebot3_node
    scan_timeout: 0.5
    odom_timeout: 0.5
    watchdog_rate: 10.0
    odom_frame: odom
    base_frame: base_footprint
    # turtlebot3_node takes Twist on cmd_vel; it has no ros2_control wheel controller
    cmd_vel_topic: cmd_vel
    cmd_vel_stamped: false
    wheel_topic: ""
    lookahead: 1.0
    diagnostics_rate: 1.0
