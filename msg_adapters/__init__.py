"""Conversions between ROS 2 messages and the core array containers."""
