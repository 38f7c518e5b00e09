"""Subcommands of ``fusion-poly``, one module each, discovered by :mod:`fusion_poly_ros.cli`.

A command module defines ``NAME: str``, ``HELP: str``, ``add_arguments(parser)`` and
``run(args) -> int``. Modules whose name starts with ``_`` are skipped. Import heavy or
optional dependencies (nuscenes, rclpy, matplotlib) inside ``run`` so that one command's
missing extra does not break the others or ``--help``.
"""
