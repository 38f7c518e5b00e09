"""Locating the package's config files without ament_index (AMENT_PREFIX_PATH is unset with the wheels)."""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "fusion_poly_ros"
_PACKAGE_DIR = Path(__file__).resolve().parent


def _candidate_dirs() -> list[Path]:
    """Config dirs in search order: source checkout, then the installed share dirs."""
    dirs = []
    repo_root = _PACKAGE_DIR.parent
    if (repo_root / "package.xml").is_file() and (repo_root / "setup.py").is_file():
        dirs.append(repo_root / "config")
    dirs.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    # <prefix>/lib/pythonX.Y/site-packages/fusion_poly_ros -> <prefix> (colcon or --prefix installs)
    install_prefix = _PACKAGE_DIR.parents[3] if len(_PACKAGE_DIR.parents) > 3 else None
    if install_prefix is not None and _PACKAGE_DIR.parent.name in ("site-packages", "dist-packages"):
        share = install_prefix / "share" / PACKAGE / "config"
        if share not in dirs:
            dirs.append(share)
    return dirs


def config_path(name: str) -> Path:
    """Path of ``config/<name>``: from the source checkout if present, else from the installed share dir.

    Raises ValueError for a name that is not a plain file name and FileNotFoundError
    (listing every place searched) when no copy exists.
    """
    if not name or Path(name).name != name or name in (".", ".."):
        raise ValueError(f"config name must be a plain file name, got {name!r}")
    searched = _candidate_dirs()
    for directory in searched:
        path = directory / name
        if path.is_file():
            return path
    places = ", ".join(str(d) for d in searched)
    raise FileNotFoundError(f"config file {name!r} not found in: {places}")
