"""The AeroAct simulator: procedural city, renderer, kinematic UAV, episodes, ROS bridge."""
