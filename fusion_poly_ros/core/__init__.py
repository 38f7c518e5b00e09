"""Pure numpy/scipy/numba tracking core (no ROS imports)."""
