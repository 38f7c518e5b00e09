"""nuScenes tracking evaluation: a vectorised engine that reproduces the devkit's TrackingEval numbers."""
