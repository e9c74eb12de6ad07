"""driver_node in parts, as controller/ is: parameters and DriverConfig (config), the
ROS-free period (cycle), /diagnostics (diagnostics) and the rclpy lifecycle node (node, not
imported here: importing the cycle needs no executor)."""
