"""Pure numpy/scipy/shapely tracking core (no ROS imports)."""
