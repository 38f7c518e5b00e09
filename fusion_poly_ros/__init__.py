"""Fusion-Poly LiDAR-camera 3D multi-object tracking for ROS 2 Jazzy."""

__version__ = "0.1.0"
