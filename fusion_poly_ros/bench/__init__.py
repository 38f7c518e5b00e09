"""Benchmarks (`fusion-poly bench`): `core` times the tracker on the synthetic streams of `scenes` (which also
holds the camera rig they use), `node` measures the running node over DDS, `env` pins the process and limits
BLAS threads. Imports nothing: `env` must run before numpy loads.
"""
