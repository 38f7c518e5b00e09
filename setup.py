"""Build script for fusion_poly_ros: ament_python layout that also installs with plain pip."""
import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "fusion_poly_ros"
HERE = Path(__file__).resolve().parent


def read_version() -> str:
    """Single source of truth: __version__ in fusion_poly_ros/__init__.py."""
    text = (HERE / PACKAGE / "__init__.py").read_text(encoding="utf-8")
    match = re.search(r'^__version__ = "([^"]+)"', text, re.MULTILINE)
    if match is None:
        raise RuntimeError(f"{PACKAGE}/__init__.py: no __version__ found")
    return match.group(1)


# Exact pins of the ROS 2 Jazzy wheels; the Makefile installs the same pins.
ROS_REQUIRES = [
    "ros-jazzy-rclpy[fastrtps]==7.1.6",
    "ros-jazzy-common-interfaces==5.3.6",
]

setup(
    name=PACKAGE,
    version=read_version(),
    description="Fusion-Poly LiDAR-camera 3D multi-object tracking as a ROS 2 Jazzy node",
    license="Apache-2.0",
    python_requires=">=3.10,<3.14",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=[
        # numpy<2 is mandatory (nuscenes-devkit and the ROS wheels are built against numpy 1.x);
        # the upper bounds keep the tested release lines so that no newer release drags numpy 2 in.
        "numpy>=1.26,<2",
        "scipy>=1.11,<1.18",
        "pyyaml>=6.0",
        "rosbags>=0.11.9,<0.12",
        "mcap>=1.6,<2",
        "tqdm>=4.60",
        "matplotlib>=3.8,<3.12",
        "threadpoolctl>=3.1",  # single-threaded BLAS: batched small matrices are ~100x slower with threads
        # GAAM's and the projection's per-box kernels (core/kernels.py); 0.68 supports numpy 1.22-2.5
        "numba==0.68.0",
    ],
    extras_require={
        "ros": ROS_REQUIRES,
        # shapely: the exact polygon reference of the compiled BEV intersection and the projection tests
        "test": ["pytest>=8", "hypothesis>=6", "shapely>=2.0,<2.2"],
        "eval": [
            "nuscenes-devkit==1.2.0",
            "motmetrics==1.4.0",
            "pandas<3",
            "opencv-python-headless<4.12",
            "numpy<2",
        ],
        # fusion-poly tune and replay --engine ray. pyarrow (a Ray Tune dependency) is held at 21.0.0: later
        # releases need numpy 2.
        "tune": [
            "ray[tune]==2.60.0",
            "optuna==5.0.0",
            "pyarrow==21.0.0",
            "numpy<2",
        ],
    },
    zip_safe=False,
    entry_points={
        "console_scripts": [
            "fusion-poly = fusion_poly_ros.cli:main",
            "fusion_poly_node = fusion_poly_ros.node:main",
        ],
    },
)
