"""nuScenes input/output: table reader, detection/tracking file formats, synthetic dataset generator."""
