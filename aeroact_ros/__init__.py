"""aeroact_ros: vision-language UAV navigation (AeroAct) for ROS 2 Jazzy."""

__version__ = "0.1.0"
