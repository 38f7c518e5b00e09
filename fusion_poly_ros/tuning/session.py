"""One way into Ray for tune and replay: a local cluster kept on this machine, or an existing one by address.

Local (`address=None`): `ray.init` starts a head with `jobs` CPUs whose every server listens on 127.0.0.1 only
(Ray's macOS single-node mode: the node address is loopback, not the address of the interface that routes
outside), no dashboard, usage statistics off, token authentication with a random token kept in the session
directory (not in ~/.ray), workers at the command's own niceness, its session files under `temp_root` (a new
temporary directory when not given); `ray.shutdown()` stops every process it started. With `address`
("ray://HOST:PORT", or "auto" on a cluster node) the same code runs as a driver of that cluster, with that
cluster's own network and authentication settings. A session opened while another is open in this process
reuses it (tests run several searches on one local cluster).
"""
from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from fusion_poly_ros.errors import UserError

# Set before ray is imported: no usage report, no per-task event logging, the old Tune output, worker niceness.
_QUIET_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_USAGE_STATS_PROMPT_ENABLED": "0",
              "RAY_ENABLE_RECORD_ACTOR_TASK_LOGGING": "0", "RAY_DEDUP_LOGS": "0",
              "RAY_AIR_NEW_OUTPUT": "0", "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
              "RAY_TRAIN_V2_ENABLED": "0",
              "RAY_worker_niceness": "0"}     # workers at the command's niceness (Ray adds 15 by default)


def import_ray():
    """The ray module, or a UserError telling how to install the optional extra."""
    for key, value in _QUIET_ENV.items():
        os.environ.setdefault(key, value)
    try:
        import ray
    except ImportError as exc:
        raise UserError("this command needs Ray: pip install 'fusion_poly_ros[tune]'") from exc
    return ray


@contextlib.contextmanager
def ray_session(address: str | None, jobs: int, temp_root: str | Path | None = None) -> Iterator[object]:
    """A connected Ray (local head with `jobs` CPUs, or the cluster at `address`), shut down on exit."""
    if "ray" in sys.modules and import_ray().is_initialized():
        yield sys.modules["ray"]
        return
    own_temp = temp_root is None
    temp = Path(tempfile.mkdtemp(prefix="fpray-")) if own_temp else Path(temp_root)
    saved_env = {k: os.environ.get(k) for k in _SESSION_ENV}
    try:
        if address is None:
            _local_token(temp)        # before ray reads its config
            os.environ[_LOOPBACK_ENV] = "0"
        ray = import_ray()
        _loopback_only(ray, address is None)
        if address is None:
            ray.init(num_cpus=jobs, include_dashboard=False, _node_ip_address="127.0.0.1",
                     _temp_dir=str(temp), log_to_driver=False, logging_level="ERROR")
        else:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
    except Exception as exc:       # connection refused, bad address: a user problem, not a traceback
        _restore(saved_env)
        if own_temp:
            shutil.rmtree(temp, ignore_errors=True)
        if isinstance(exc, UserError):
            raise
        raise UserError(f"cannot start or reach Ray ({address or 'local'}): {exc}") from exc
    try:
        yield ray
    finally:
        ray.shutdown()
        _restore(saved_env)
        _loopback_only(ray, False)
        if own_temp:
            shutil.rmtree(temp, ignore_errors=True)


# Off, Ray takes 127.0.0.1 as this node's address (as on macOS) instead of the address of the interface that
# routes outside, so the node's own servers (runtime-env agent, object manager) bind to loopback.
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
_SESSION_ENV = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_TOKEN", _LOOPBACK_ENV)
_TOKEN = secrets.token_hex(32)      # one per process: Ray's C++ side caches the first token it reads


def _local_token(temp: Path) -> None:
    """Token authentication for the local cluster, the token in `temp` (not in ~/.ray, Ray's default)."""
    path = temp / "auth_token"
    path.write_text(_TOKEN)
    path.chmod(0o600)
    os.environ.pop("RAY_AUTH_TOKEN", None)
    os.environ.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(path))
    if "ray" in sys.modules:          # ray caches its config at import: re-read the environment
        sys.modules["ray"]._raylet.Config.initialize("")


def _loopback_only(ray, local: bool) -> None:
    """The node-address switch above, also when ray was imported before the environment was set."""
    constants = ray._private.ray_constants
    constants.ENABLE_RAY_CLUSTER = (not local) and (os.environ.get(_LOOPBACK_ENV, "1").lower() not in ("0", "false"))


def _restore(saved: dict[str, str | None]) -> None:
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def ray_map(fn: Callable[[Any], Any], args: Sequence[Any], jobs: int, address: str | None, progress: bool,
            desc: str, unit: str = "bag") -> list:
    """[fn(a) for a in args] as Ray tasks of one CPU each, results in the order of `args`, with a progress bar."""
    from tqdm import tqdm
    with ray_session(address, jobs) as ray:
        task = ray.remote(num_cpus=1)(fn)
        refs = [task.remote(a) for a in args]
        out = []
        with tqdm(total=len(refs), desc=desc, unit=unit, disable=not progress) as bar:
            for ref in refs:
                out.append(ray.get(ref))
                bar.update()
        return out
