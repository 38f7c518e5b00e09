"""fusion-poly tune and replay --engine ray on a local Ray (2 CPUs) and the 2-scene synthetic bags."""
from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import pytest

from bags_data import SPLIT, dataset

from fusion_poly_ros.bags.replay import replay_bags
from fusion_poly_ros.cli import main
from fusion_poly_ros.core.config import default_config, load_config
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.synth import VERSION
from fusion_poly_ros.tuning.run import tune
from fusion_poly_ros.tuning.session import ray_session
from fusion_poly_ros.tuning.space import parse_space

PARAMS = ["sf_thre_3d=0.1:0.9", "theta_del=0.02:0.3"]
TRIALS = 4


def _stat(pid: str) -> tuple[int, str] | None:
    """(parent pid, state) of a process, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), fields[0]


def _descendants(root: int) -> set[int]:
    """Live processes below `root` (Ray's gcs_server, raylet, agents and workers below the test process)."""
    children: dict[int, list[int]] = {}
    for p in Path("/proc").iterdir():
        st = _stat(p.name) if p.name.isdigit() else None
        if st is not None and st[1] != "Z":
            children.setdefault(st[0], []).append(int(p.name))
    found, todo = set(), [root]
    while todo:
        for c in children.get(todo.pop(), []):
            found.add(c)
            todo.append(c)
    return found


def _ray_processes(root: int) -> set[int]:
    """The Ray processes below `root` (not, e.g., multiprocessing's resource tracker of the replay pool)."""
    def is_ray(pid: int) -> bool:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            return False
        return cmd.startswith("ray::") or "/site-packages/ray/" in cmd
    return {p for p in _descendants(root) if is_ray(p)}


def _alive(pids: set[int]) -> set[int]:
    return {p for p in pids if (st := _stat(str(p))) is not None and st[1] != "Z"}


_LOOPBACK = {"0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000"}


def _listening_addresses(pids: set[int]) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp* shows them) of the TCP sockets these processes listen on."""
    inodes = set()
    for pid in pids:
        try:
            links = [os.readlink(f) for f in Path(f"/proc/{pid}/fd").iterdir()]
        except OSError:
            continue
        inodes.update(link[8:-1] for link in links if link.startswith("socket:["))
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for row in Path(table).read_text().splitlines()[1:]:
            cols = row.split()
            if cols[3] == "0A" and cols[9] in inodes:          # state LISTEN
                found.add(cols[1].split(":")[0])
    return found


@pytest.fixture(scope="module")
def ray_temp():
    """One local Ray for the module; afterwards no Ray process of it is left and nothing went to ~/.ray."""
    token = Path.home() / ".ray" / "auth_token"
    had_token = token.exists()
    temp = Path(tempfile.mkdtemp(prefix="fpray-test-"))
    try:
        with ray_session(None, 2, temp) as ray:
            assert ray.get([ray.remote(lambda: 1).remote() for _ in range(2)]) == [1, 1]
            ray_pids = _ray_processes(os.getpid())
            assert len(ray_pids) >= 4                           # gcs_server, raylet, 2 workers at least
            addresses = _listening_addresses(ray_pids)
            assert addresses and addresses <= _LOOPBACK         # every server of the local Ray on loopback only
            yield temp
            ray_pids |= _ray_processes(os.getpid())
        deadline = time.monotonic() + 30
        while _alive(ray_pids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(ray_pids)                             # nothing left behind, orphans included
        assert token.exists() == had_token
    finally:
        shutil.rmtree(temp, ignore_errors=True)      # also after a failed check


@pytest.fixture(scope="module")
def first(ray_temp, tmp_path_factory):
    """The CLI on the 2 scenes: bicycle and car, Optuna, 4 trials, 2 workers, seed 3: (out dir, printed)."""
    out = tmp_path_factory.mktemp("tune")
    d = dataset()
    argv = ["tune", "--bags", str(d.bags), "--dataroot", str(d.root), "--version", VERSION, "--split", SPLIT,
            "--classes", "bicycle,car", "--trials", str(TRIALS), "--jobs", "2", "--seed", "3", "--out", str(out)]
    for p in PARAMS:
        argv += ["--param", p]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(argv) == 0
    return out, printed.getvalue()


def _rows(out: Path) -> list[dict]:
    with open(out / "trials.csv") as f:
        return list(csv.DictReader(f))


def test_tune_writes_a_loadable_best_config_every_trial_and_a_plot(first):
    first, printed = first
    rows = _rows(first)
    assert [r["trial"] for r in rows] == [str(i) for i in range(TRIALS)]
    assert all(r["status"] == "ok" and r["error"] == "" for r in rows)
    shipped = default_config().raw["classes"]
    base = rows[0]          # the first trial is the base config
    assert float(base["bicycle.sf_thre_3d"]) == shipped["bicycle"]["sf_thre_3d"]
    assert float(base["car.theta_del"]) == shipped["car"]["theta_del"]
    for r in rows[1:]:
        assert 0.1 <= float(r["bicycle.sf_thre_3d"]) <= 0.9 and 0.02 <= float(r["car.theta_del"]) <= 0.3
        objective = (float(r["amota.bicycle"]) + float(r["amota.car"])) / 2
        assert float(r["objective"]) == pytest.approx(objective, abs=1e-4)
    best = max(rows, key=lambda r: float(r["objective"]))
    cfg = load_config(first / "best.yaml")
    raw = cfg.raw["classes"]
    for key in ("bicycle.sf_thre_3d", "car.sf_thre_3d", "bicycle.theta_del", "car.theta_del"):
        cls, param = key.split(".")
        assert raw[cls][param] == pytest.approx(float(best[key]), rel=1e-5)
    assert raw["bus"] == shipped["bus"]      # an untuned class keeps its values
    md = (first / "trials.md").read_text().splitlines()
    assert len(md) == 2 + TRIALS
    assert (first / "amota_vs_params.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"tune: {TRIALS} trials, 0 failed" in printed and f"best trial {best['trial']}" in printed


def test_the_same_seed_gives_the_same_trials(first, tmp_path):
    first, _ = first
    d = dataset()
    again = tune([d.bags], d.root, VERSION, SPLIT, default_config(), PARAMS, ["bicycle", "car"], tmp_path,
                 trials=TRIALS, jobs=2, seed=3, progress=False)
    rows = _rows(first)
    keys = [dim.key for dim in again.dims]
    assert [{k: f"{r.values[k]:g}" for k in keys} for r in again.records] == [{k: r[k] for k in keys} for r in rows]
    assert [f"{r.metrics['objective']:.4f}" for r in again.records] == [r["objective"] for r in rows]


def test_a_failing_trial_is_reported_not_dropped(ray_temp, tmp_path, capsys):
    d = dataset()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "scene-9999.mcap").write_bytes(b"not an mcap file")
    argv = ["tune", "--bags", str(d.bags), str(broken / "scene-9999.mcap"), "--dataroot", str(d.root),
            "--version", VERSION, "--split", SPLIT, "--param", "alpha", "--classes", "car", "--trials", "2",
            "--jobs", "2", "--out", str(tmp_path / "out")]
    assert main(argv) == 1
    rows = _rows(tmp_path / "out")
    assert [r["status"] for r in rows] == ["failed", "failed"]
    assert all("scene-9999.mcap" in r["error"] for r in rows)
    printed = capsys.readouterr().out
    assert "tune: 2 trials, 2 failed" in printed and "trial 1 failed:" in printed and "scene-9999.mcap" in printed
    assert not (tmp_path / "out" / "best.yaml").exists()


def test_replay_on_ray_gives_the_bytes_of_the_process_pool(ray_temp, tmp_path):
    bags = dataset().bags
    replay_bags([bags], default_config(), out=tmp_path / "pool.json", out_bag=tmp_path / "pool.mcap", jobs=2)
    replay_bags([bags], default_config(), out=tmp_path / "ray.json", out_bag=tmp_path / "ray.mcap", jobs=2,
                engine="ray")
    assert (tmp_path / "ray.json").read_bytes() == (tmp_path / "pool.json").read_bytes()
    assert (tmp_path / "ray.mcap").read_bytes() == (tmp_path / "pool.mcap").read_bytes()
    assert len(json.loads((tmp_path / "ray.json").read_text())["results"]) == len(dataset().tables.sample_tokens())


@pytest.mark.parametrize("params, classes, message", [
    (["sf_thre_3d=0.5:1.5"], None, r"inside the loader's range \[0, 1\]"),
    (["max_age"], None, "give a range"),
    (["motion_model"], None, "not a numeric config parameter"),
    (["alpha"], ["tram"], "--classes tram: not a tracking class"),
    (["alpha", "alpha=0.1:0.2"], ["car"], "car.alpha named twice"),
    ([], None, "at least one --param"),
])
def test_bad_search_spaces_are_user_errors(params, classes, message):
    with pytest.raises(UserError, match=message):
        parse_space(params, classes, default_config().raw)


def test_a_space_has_one_dimension_per_class_of_a_per_class_parameter():
    dims = parse_space(["theta_fm=0.5:1.9", "fate.gamma=1:100"], ["bicycle", "pedestrian"], default_config().raw)
    assert [d.key for d in dims] == ["bicycle.theta_fm", "pedestrian.theta_fm", "fate.gamma"]
    assert dims[0].base == default_config().raw["classes"]["bicycle"]["theta_fm"]
    assert dims[2].grid(3) == [1.0, 50.5, 100.0]


def test_coordinate_search_settles_one_dimension_at_a_time_on_its_class():
    from fusion_poly_ros.tuning.search import _searchers
    _, Coordinate = _searchers()
    dims = parse_space(["sf_thre_3d=0.2:0.6", "alpha=0.4:0.8"], ["bicycle", "car"], default_config().raw)
    search = Coordinate(dims, points=3, jobs=2)
    # bicycle AMOTA peaks at sf_thre_3d 0.4, car's at 0.6; alpha only moves car's, best at 0.8; bicycle's alpha
    # ties everywhere, so it keeps its shipped value
    def result(cfg):
        bike = {0.2: 0.5, 0.4: 0.7, 0.6: 0.6}.get(cfg["bicycle.sf_thre_3d"], 0.55)
        car = {0.2: 0.8, 0.4: 0.82, 0.6: 0.85}.get(cfg["car.sf_thre_3d"], 0.81) + (cfg["car.alpha"] - 0.7) / 10
        return {"objective": (bike + car) / 2, "amota": 0.0, "amota.bicycle": bike, "amota.car": car}
    seen, n = [], 0
    while True:
        batch = []
        while (cfg := search.suggest(f"t{n}")) not in (None, "FINISHED"):
            batch.append((f"t{n}", cfg))
            n += 1
        if cfg == "FINISHED" and not batch:
            break
        assert len(batch) <= 2
        for trial_id, cfg in batch:
            seen.append(cfg)
            search.on_trial_complete(trial_id, result(cfg))
    shipped = {d.key: d.base for d in dims}
    assert seen[0] == shipped                                  # the base config first
    assert [c["bicycle.sf_thre_3d"] for c in seen[1:4]] == [0.2, 0.4, 0.6]
    assert all(c["car.sf_thre_3d"] == shipped["car.sf_thre_3d"] for c in seen[1:4])
    assert search.current == {"bicycle.sf_thre_3d": 0.4, "car.sf_thre_3d": 0.6, "bicycle.alpha": shipped["bicycle.alpha"],
                              "car.alpha": 0.8}
    # shipped values on a grid are not run again: car sf_thre_3d 0.2, bicycle alpha 0.6
    assert len(seen) == 1 + 3 + 2 + 2 + 3
