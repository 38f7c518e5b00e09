"""Coverage decisions on constructed scenes, and how uncovered detections and tracks are judged."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion_poly_ros.core.config import default_config, from_dict
from fusion_poly_ros.core.coverage import covered
from fusion_poly_ros.core.projection import project_into
from fusion_poly_ros.core.types import CameraView
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CLASS_INDEX, Tick
from fusion_poly_ros.bags import layout
from fusion_poly_ros.bags.bagio import read_messages
from fusion_poly_ros.bags.replay import DECODERS
from fusion_poly_ros.pipeline import Pipeline, PipelineSettings
import node_bag
from scene import cameras_at, sync_tick
from test_pipeline import role

BIKE, CAR = CLASS_INDEX["bicycle"], CLASS_INDEX["car"]


def _on():
    """The shipped config with coverage-aware evidence on."""
    return default_config().with_switches(coverage=True)


def _box(x, y, cls=CAR):
    size = (1.95, 4.6, 1.7) if cls == CAR else (0.6, 1.7, 1.3)
    return [x, y, 0.8, *size, 0.0]


def _front_only(stamp=0.0):
    return tuple(c for c in cameras_at(stamp, np.zeros((0, 7)), np.zeros(0, int)) if c.name == "CAM_FRONT")


def test_front_camera_covers_only_what_lies_in_front_inside_its_image():
    boxes = np.array([
        _box(15.0, 0.0),      # straight ahead
        _box(-15.0, 0.0),     # behind the camera
        _box(1.0, 25.0),      # to the left: in front of the camera plane but far outside the image
        _box(1.9, 0.0),       # cut by the camera plane (corners behind it): cannot be fused
        _box(40.0, 8.0)])     # ahead, towards the image's left edge
    assert covered(boxes, _front_only()).tolist() == [True, False, False, False, True]


def test_the_full_rig_covers_all_around_and_no_camera_covers_nothing():
    above = [0.0, 0.0, 30.0, 2.0, 2.0, 2.0, 0.0]                        # outside every image
    boxes = np.array([_box(15.0, 0.0), _box(-15.0, 0.0), _box(1.0, 25.0), _box(0.0, -25.0), above])
    rig = cameras_at(0.0, np.zeros((0, 7)), np.zeros(0, int))
    assert covered(boxes, rig).tolist() == [True, True, True, True, False]
    assert not covered(boxes, ()).any()
    without_back = tuple(c for c in rig if c.name != "CAM_BACK")        # its messages stopped
    assert covered(boxes, without_back).tolist() == [True, False, True, True, False]


def _random_boxes(n, rng):
    """Boxes all around the ego and above it, near and far, some tiny, some huge, some cut by camera planes."""
    boxes = np.empty((n, 7))
    boxes[:, :2] = rng.uniform(-60, 60, (n, 2)) * rng.choice([0.05, 1.0], (n, 1))
    boxes[:, 2] = rng.uniform(-3, 12, n)
    boxes[:, 3:6] = rng.uniform(0.0, 12.0, (n, 3)) * rng.choice([0.01, 1.0], (n, 1))
    boxes[:, 6] = rng.uniform(-4, 4, n)
    return boxes


@pytest.mark.parametrize("seed", [0, 1])
def test_covered_equals_any_valid_projection(seed):
    """The compiled coverage against what it replaced, project_into's validity in any camera: the rig, a rig
    moved and turned, one camera, a camera with a non-standard K (no side culling) and a tiny image."""
    rng = np.random.default_rng(seed)
    boxes = _random_boxes(3000, rng)
    rig = cameras_at(0.0, np.zeros((0, 7)), np.zeros(0, int))
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("z", 0.7).as_matrix()
    pose[:3, 3] = [3.0, -2.0, 0.0]
    moved = cameras_at(0.0, np.zeros((0, 7)), np.zeros(0, int), ego2world=pose)
    front = _front_only()[0]
    skew = CameraView("SKEW", 0.0, front.K + np.array([[0, 0, 0], [0, 0, 0], [1e-4, 0, 0]]), front.world_to_cam,
                      front.width, front.height, front.dets)
    tiny = CameraView("TINY", 0.0, front.K, front.world_to_cam, 3, 2, front.dets)
    for cameras in (rig, moved, rig[:1], (skew,), (tiny,), (tiny, skew) + rig[3:]):
        expect = project_into(boxes, cameras)[1].any(axis=0)
        assert np.array_equal(covered(boxes, cameras), expect)
    assert covered(np.zeros((0, 7)), rig).shape == (0,)
    wall = np.array([[10.0, 0.0, 0.8, 200.0, 1.0, 60.0, 0.0]])    # fills CAM_FRONT's image, every corner outside
    front = _front_only()
    assert covered(wall, front).tolist() == project_into(wall, front)[1][0].tolist() == [True]


def test_a_low_scoring_bicycle_survives_only_where_no_camera_could_confirm_it():
    bike = np.array([_box(-15.0, 0.0, BIKE)])                 # behind the ego: CAM_BACK's area
    score = [0.5]                                             # below sf_thre_3d 0.85, above the uncovered one
    p = default_config().classes
    assert p.sf_thre_3d_uncovered[BIKE] < 0.5 < p.sf_thre_3d[BIKE]
    seen_not_found = sync_tick(0.0, bike, [BIKE], scores=score, visible=np.array([False]))
    assert len(FusionPolyTracker(_on()).step(seen_not_found)) == 0     # evidence against it
    dead_back = Tick(0.0, True, seen_not_found.dets3d,
                     tuple(c for c in seen_not_found.cameras if c.name != "CAM_BACK"))
    trk = FusionPolyTracker(_on())
    out = trk.step(dead_back)
    assert trk.tracks.score[0] == pytest.approx(0.5)                             # LiDAR-only: its own s3D
    assert len(out) == 1 and out.score[0] == pytest.approx(0.5 * p.score_scale_uncovered[BIKE])
    official = FusionPolyTracker(default_config().with_switches(coverage=False))
    assert len(official.step(dead_back)) == 0


def test_an_uncovered_bicycle_is_reported_below_a_confirmed_one_of_the_same_3d_score():
    """Two bicycles with s3D 0.5 at every sync tick: one behind the ego, where CAM_BACK is dead (LiDAR-only,
    slow decay), one ahead and confirmed by CAM_FRONT's 2D box (score 0.9). The lifecycle scores the LiDAR-only
    one higher after two keyframes; its reported score is scaled by score_scale_uncovered (0.5), which ranks it
    below the confirmed one."""
    p = default_config().classes
    bikes = np.array([_box(-15.0, 0.0, BIKE), _box(15.0, 0.0, BIKE)])
    trk = FusionPolyTracker(_on())
    for t in (0.0, 0.5, 1.0):
        tick = sync_tick(t, bikes, [BIKE, BIKE], scores=[0.5, 0.5])
        out = trk.step(Tick(t, True, tick.dets3d, tuple(c for c in tick.cameras if c.name != "CAM_BACK")))
    order = np.argsort(trk.tracks.X[:, 0])                                      # behind, ahead
    assert trk.tracks.covered[order].tolist() == [False, True]
    behind, ahead = trk.tracks.score[order]
    assert behind > ahead                                                       # lifecycle scores
    reported = out.score[np.argsort(out.boxes[:, 0])]
    assert reported.tolist() == pytest.approx([p.score_scale_uncovered[BIKE] * behind, ahead])
    assert reported[0] < reported[1]


def test_uncovered_tracks_do_not_decay_at_async_ticks_and_update_without_the_2d_term():
    cfg = _on()
    p = cfg.classes
    trk = FusionPolyTracker(cfg)
    car = np.array([_box(-15.0, 0.0)])
    trk.step(sync_tick(0.0, car, [CAR], scores=[0.8]))                 # mix birth, CAM_BACK covers it
    s0 = float(trk.tracks.score[0])
    others = tuple(c for c in cameras_at(0.25, car, np.array([CAR])) if c.name != "CAM_BACK")
    trk.step(Tick(0.25, False, cameras=others))                         # only cameras that cannot see it
    assert trk.tracks.covered.tolist() == [False]
    assert trk.tracks.score[0] == pytest.approx(s0)                    # not observable: no decay
    back = tuple(c for c in cameras_at(0.5, car, np.array([CAR]), visible=np.array([False])))
    trk.step(Tick(0.5, False, cameras=back))                            # CAM_BACK sees nothing: a miss
    assert trk.tracks.covered.tolist() == [True]
    assert trk.tracks.score[0] == pytest.approx(p.sigma_async[CAR] * s0)
    s1 = float(trk.tracks.score[0])
    trk.step(Tick(1.0, True, sync_tick(1.0, car, [CAR], scores=[0.6]).dets3d, others))
    want = 1 - (1 - p.sigma_sync_uncovered[CAR] * s1) * (1 - 0.6)         # s3D alone, no alpha
    assert trk.tracks.score[0] == pytest.approx(want)


def test_uncovered_tracks_are_deleted_by_their_own_threshold():
    raw = _on().raw
    raw["classes"]["car"]["theta_del_uncovered"] = 0.6
    trk = FusionPolyTracker(from_dict(raw))
    car = np.array([_box(-15.0, 0.0)])
    trk.step(sync_tick(0.0, car, [CAR], scores=[0.5], cams=False))       # born uncovered, score 0.5
    trk.step(Tick(0.5, True, cameras=cameras_at(0.5, car, np.array([CAR]))))     # covered: theta_del 0.07
    assert len(trk.tracks) == 1
    trk.step(Tick(1.0, True))                                            # uncovered: average < 0.6
    assert len(trk.tracks) == 0


def test_a_camera_whose_messages_stop_no_longer_covers_its_area(tmp_path):
    """Through the Pipeline: CAM_BACK's 2D messages stop at 1.5 s; the buffer leaves it out of later ticks
    (counted as missing), so the car behind the ego becomes uncovered and is kept, the car ahead stays covered."""
    bag = node_bag.write_bag(tmp_path / "bag")
    stop = int((node_bag.T0 + 1.5) * 1e9)
    back_2d = layout.camera_topic("CAM_BACK", "detections_2d")
    msgs = sorted((m for m in read_messages(bag) if not (m.topic == back_2d and m.log_time > stop)),
                  key=lambda m: m.log_time)
    pipe = Pipeline(_on(), PipelineSettings(cameras=node_bag.CAMERAS))
    seen = []                    # (time, cameras of the tick, coverage of the track nearest the rear / front car)
    step = pipe.tracker.step

    def recording_step(tick):                 # one input can complete several ticks: record after each one
        out = step(tick)
        t_rel = tick.stamp - node_bag.T0
        seen.append((t_rel, {c.name for c in tick.cameras}, _covered_near(pipe, t_rel, 1),
                     _covered_near(pipe, t_rel, 0)))
        return out

    pipe.tracker.step = recording_step
    for m in msgs:
        _feed(pipe, m)
    pipe.flush()
    before = [s for s in seen if 0.5 < s[0] < 1.4]
    after = [s for s in seen if s[0] > 2.0]
    assert before and after
    assert all(s[2] == ("CAM_BACK" in s[1]) and s[3] == ("CAM_FRONT" in s[1]) for s in before)
    assert all(s[1] == {"CAM_FRONT"} and s[2] is False and s[3] is True for s in after)
    assert pipe.drop_counts().get("buffer.missing_camera.CAM_BACK", 0) > 0
    assert _covered_near(pipe, node_bag.DURATION - 0.1, 1) is False   # the rear car is still tracked, uncovered


def _feed(pipe: Pipeline, m) -> None:
    """One bag message into the pipeline at its log time, as replay does."""
    kind, cam = role(m.topic)
    now, decoded = m.log_time * 1e-9, DECODERS[kind](m.msg)
    if kind == "camera_info":
        pipe.camera_info(cam, decoded)
    elif kind == "extrinsics":
        pipe.extrinsics(cam, decoded)
    elif kind == "detections_2d":
        pipe.camera(cam, decoded, now)
    else:
        {"lidar": pipe.lidar, "odometry": pipe.odometry}[kind](decoded, now)
    pipe.poll(now)


def _covered_near(pipe: Pipeline, t: float, obj: int) -> bool | None:
    """Coverage of the track within 2 m of scripted object `obj` at bag time t (None: no such track)."""
    tr = pipe.tracker.tracks
    d = np.linalg.norm(tr.X[:, :2] - node_bag.world_objects(t).boxes[obj, :2], axis=1)
    return bool(tr.covered[np.argmin(d)]) if len(d) and d.min() < 2.0 else None
