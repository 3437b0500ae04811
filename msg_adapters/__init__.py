"""Pure conversions between ROS messages, numpy arrays and MAVLink (no rclpy import at module level)."""
