"""Synthetic world of the nuScenes generator: a smooth ego drive, class-typical road users, BEV occlusion.

The ego follows a CTRV-like model integrated on a 50 ms grid (speed tracks a commanded speed under
acceleration limits, the yaw rate tracks a commanded yaw rate through a lag) and drives, turns and
stops. Its route is the road: traffic drives along lanes offset from it (so it turns where the road
turns), some vehicles turn off it as free CTRV movers, vehicles park along its kerbs, pedestrians walk
the sidewalks or cross, bicycles ride bike lanes. Candidates that would overlap the ego or an accepted
road user are re-drawn.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion_poly_ros.core.geometry import footprint
from fusion_poly_ros.core.kalman import wrap_angle
from fusion_poly_ros.core.types import CLASS_INDEX

DT = 0.05
EGO_SIZE = (1.9, 4.8, 1.8)    # w, l, h

# Per class (tracker order): nuScenes category, mean size (w, l, h), relative size spread.
CATEGORY: dict[str, str] = {
    "bicycle": "vehicle.bicycle", "bus": "vehicle.bus.rigid", "car": "vehicle.car",
    "motorcycle": "vehicle.motorcycle", "pedestrian": "human.pedestrian.adult",
    "trailer": "vehicle.trailer", "truck": "vehicle.truck",
}
MEAN_SIZE = np.array([[0.62, 1.72, 1.30], [2.95, 11.2, 3.50], [1.95, 4.62, 1.73], [0.78, 2.12, 1.47],
                      [0.67, 0.73, 1.76], [2.90, 12.3, 3.90], [2.50, 6.90, 2.85]])
SIZE_SPREAD = np.array([0.06, 0.05, 0.07, 0.07, 0.08, 0.08, 0.12])

# Lateral offset from the road centre line (m, to the left), per placement role.
_LATERAL = {"same": -3.5, "opp": 3.5, "bike_same": -6.0, "bike_opp": 6.0, "park": 8.2, "walk": 10.8,
            "cross": 10.6, "stand": 11.0}


@dataclass(frozen=True)
class Trajectories:
    """States of N movers on the time grid `t` (seconds from the scene start)."""

    t: np.ndarray        # (T,)
    xy: np.ndarray       # (N, T, 2)
    yaw: np.ndarray      # (N, T), unwrapped
    speed: np.ndarray    # (N, T)

    def at(self, time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (N, 2), yaw (N,), speed (N,)) at `time`, linearly interpolated."""
        i = int(np.clip(np.searchsorted(self.t, time) - 1, 0, len(self.t) - 2))
        a = float(np.clip((time - self.t[i]) / (self.t[i + 1] - self.t[i]), 0.0, 1.0))
        xy = (1 - a) * self.xy[:, i] + a * self.xy[:, i + 1]
        yaw = (1 - a) * self.yaw[:, i] + a * self.yaw[:, i + 1]
        return xy, yaw, (1 - a) * self.speed[:, i] + a * self.speed[:, i + 1]


@dataclass(frozen=True)
class World:
    """The ego and N road users of one scene."""

    ego: Trajectories          # N = 1
    movers: Trajectories
    label: np.ndarray          # (N,) class index
    size: np.ndarray           # (N, 3) w, l, h
    z: np.ndarray              # (N,) box centre height
    parked: np.ndarray         # (N,) never moves (parked vehicle, parked bicycle)
    statics: np.ndarray        # (S, 7) untracked static objects (barriers, cones)
    static_names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.label)

    def ego_at(self, time: float) -> tuple[np.ndarray, float]:
        xy, yaw, _ = self.ego.at(time)
        return xy[0], float(yaw[0])

    def boxes_at(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(N, 7) boxes [x, y, z, w, l, h, yaw] and (N, 2) velocities at `time`."""
        xy, yaw, speed = self.movers.at(time)
        boxes = np.concatenate([xy, self.z[:, None], self.size, yaw[:, None]], axis=1)
        return boxes, speed[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)


def integrate(t: np.ndarray, xy0, yaw0, v0, v_cmd, w_cmd, accel, decel, v_turn, tau: float = 0.6) -> Trajectories:
    """Integrate N movers over the uniform time grid `t` (T,); commands are (N, T)."""
    n, steps, dt = len(v0), len(t), float(t[1] - t[0])
    xy, yaw, v, w = np.array(xy0, float), np.array(yaw0, float), np.array(v0, float), np.zeros(len(v0))
    out_xy, out_yaw, out_v = np.empty((n, steps, 2)), np.empty((n, steps)), np.empty((n, steps))
    for k in range(steps):
        out_xy[:, k], out_yaw[:, k], out_v[:, k] = xy, yaw, v
        v = np.maximum(v + np.clip(v_cmd[:, k] - v, -decel * dt, accel * dt), 0.0)
        w = w + (w_cmd[:, k] * np.clip(v / v_turn, 0.0, 1.0) - w) * (dt / tau)
        mid = yaw + 0.5 * w * dt
        xy = xy + (v * dt)[:, None] * np.stack([np.cos(mid), np.sin(mid)], axis=1)
        yaw = yaw + w * dt
    return Trajectories(t, out_xy, out_yaw, out_v)


def make_ego(rng: np.random.Generator, duration: float, origin: np.ndarray, heading: float) -> Trajectories:
    """An ego drive with a cruise, a turn and a stop (in random order), then cruising again."""
    t = np.arange(0.0, duration + DT, DT)
    v_cmd, w_cmd = np.zeros(len(t)), np.zeros(len(t))
    start = 0.0
    for kind in list(rng.permutation(["cruise", "turn", "stop"])) + ["cruise", "turn", "cruise"]:
        length = {"cruise": rng.uniform(3.0, 6.0), "turn": rng.uniform(4.0, 6.0), "stop": rng.uniform(5.0, 7.0)}[kind]
        sel = (t >= start) & (t < start + length)
        if kind == "cruise":
            v_cmd[sel], w_cmd[sel] = rng.uniform(6.0, 11.0), rng.normal(0.0, 0.01)
        elif kind == "turn":
            v_cmd[sel], w_cmd[sel] = rng.uniform(4.5, 6.5), rng.choice([-1, 1]) * rng.uniform(0.2, 0.32)
        else:   # brake to a standstill and wait; the next segment pulls away
            v_cmd[sel] = 0.0
        start += length
    v_cmd[t >= start] = 8.0
    return integrate(t, origin[None], [heading], [rng.uniform(4.0, 9.0)], v_cmd[None], w_cmd[None],
                     np.array([2.0]), np.array([3.5]), np.array([2.0]))


@dataclass(frozen=True)
class Road:
    """The ego's route as an arc-length polyline, extended straight by 400 m at both ends."""

    s: np.ndarray         # (M,) arc length
    xy: np.ndarray        # (M, 2)
    heading: np.ndarray   # (M,) unwrapped

    @classmethod
    def of(cls, ego: Trajectories) -> "Road":
        xy = ego.xy[0]
        step = np.hypot(*np.diff(xy, axis=0).T)
        keep = np.concatenate([[True], step > 1e-3])
        xy = xy[keep]
        head0, head1 = ego.yaw[0, 0], ego.yaw[0, -1]
        xy = np.concatenate([[xy[0] - 400.0 * np.array([np.cos(head0), np.sin(head0)])], xy,
                             [xy[-1] + 400.0 * np.array([np.cos(head1), np.sin(head1)])]])
        seg = np.diff(xy, axis=0)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))]) - 400.0
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        return cls(s, xy, np.concatenate([heading, heading[-1:]]))

    def place(self, s: np.ndarray, lateral: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points `lateral` metres left of the road at arc lengths `s`, and the road heading there."""
        x, y = np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        return np.stack([x - lateral * np.sin(h), y + lateral * np.cos(h)], axis=-1), h

    def arc_of(self, time: float, ego: Trajectories) -> float:
        """Arc length of the ego at `time`."""
        xy, _, _ = ego.at(time)
        return float(self.s[np.argmin(np.hypot(*(self.xy - xy[0]).T))])


@dataclass
class _Plan:
    """Road-user candidates: class, size, rest heading, planned path, and an optional turn off the road."""

    label: list = field(default_factory=list)
    size: list = field(default_factory=list)
    heading: list = field(default_factory=list)    # for static objects: yaw relative to the road
    xy: list = field(default_factory=list)         # (T, 2) positions on the time grid
    turn: list = field(default_factory=list)       # (start time, yaw rate) of a turn off the road, or None


_REQUIRED = (("car", "same"), ("car", "opp"), ("pedestrian", "walk"), ("bicycle", "bike_same"),
             ("motorcycle", "opp"), ("bus", "same"), ("truck", "opp"), ("trailer", "park"))
_EXTRA = ((("car", "same"),) * 4 + (("car", "opp"),) * 5 + (("car", "park"),) * 6 + (("truck", "park"),)
          + (("truck", "same"),) + (("bus", "park"),) + (("trailer", "park"),) + (("bicycle", "bike_opp"),)
          + (("bicycle", "stand"),) + (("motorcycle", "same"),) + (("pedestrian", "walk"),) * 6
          + (("pedestrian", "cross"),) * 2 + (("pedestrian", "stand"),) * 3)


def _plan(rng: np.random.Generator, road: Road, ego: Trajectories, wanted: list, lane_speed: dict) -> _Plan:
    plan = _Plan()
    for cls, role, near in wanted:
        t_a, s_a = _anchor(rng, road, ego, near, straight=role == "park")
        side = rng.choice([-1.0, 1.0]) if role in ("park", "walk", "stand", "cross") else 1.0
        lateral = side * (_LATERAL[role] + rng.normal(0.0, 0.1))
        speed = _nominal_speed(rng, cls, role, lane_speed)
        direction = {"opp": -1.0, "bike_opp": -1.0, "same": 1.0, "bike_same": 1.0}.get(role, rng.choice([-1.0, 1.0]))
        if role == "cross":
            xy = _crossing(rng, road, ego.t, s_a, lateral, speed)
        else:
            xy = _along_road(rng, road, ego.t, t_a, s_a, lateral, direction * speed, role == "walk")
        c = CLASS_INDEX[cls]
        plan.label.append(c)
        plan.size.append(MEAN_SIZE[c] * np.exp(rng.normal(0.0, SIZE_SPREAD[c], 3)))
        plan.heading.append(rng.uniform(-np.pi, np.pi) if role == "stand" else
                            rng.choice([0.0, np.pi]) + rng.normal(0.0, 0.04))
        plan.xy.append(xy)
        vehicle = cls in ("car", "truck", "bus") and speed > 0
        plan.turn.append((rng.uniform(0.2, 0.7) * ego.t[-1], rng.choice([-1, 1]) * rng.uniform(0.2, 0.35))
                         if vehicle and rng.random() < 0.25 else None)
    return plan


def _anchor(rng, road: Road, ego: Trajectories, near: bool, straight: bool, tries: int = 10) -> tuple[float, float]:
    """An anchor time and road arc length near the ego then; `straight`: away from bends (for parking)."""
    for _ in range(tries):
        t_a = rng.uniform(0.1, 0.9) * ego.t[-1]
        s_a = road.arc_of(t_a, ego) + (rng.uniform(-25.0, 35.0) if near else rng.uniform(-45.0, 65.0))
        bend = np.ptp(np.interp([s_a - 9.0, s_a, s_a + 9.0], road.s, road.heading))
        if not straight or bend < 0.08:
            break
    return t_a, s_a


def _along_road(rng, road: Road, t: np.ndarray, t_a: float, s_a: float, lateral: float, velocity: float,
                wander: bool) -> np.ndarray:
    """A lane user moving at a constant signed speed along the road; walkers sway sideways a little."""
    s = s_a + velocity * (t - t_a)
    lat = lateral + (0.3 * np.sin(2 * np.pi * t / rng.uniform(6.0, 12.0) + rng.uniform(0, 2 * np.pi))
                     if wander else 0.0)
    return road.place(s, lat)[0]


def _crossing(rng, road: Road, t: np.ndarray, s_a: float, lateral: float, speed: float) -> np.ndarray:
    """A pedestrian who waits at the kerb, walks straight across the road, and waits on the other side."""
    start_xy, h = road.place(np.array([s_a]), np.array([lateral]))
    across = -np.sign(lateral) * np.array([-np.sin(h[0]), np.cos(h[0])])
    t0 = rng.uniform(0.0, 0.6) * t[-1]
    walked = np.clip(speed * (t - t0), 0.0, 2 * abs(lateral))
    return start_xy[0] + walked[:, None] * across


def _nominal_speed(rng, cls: str, role: str, lane_speed: dict) -> float:
    if role in ("park", "stand"):
        return 0.0
    if cls == "pedestrian":
        return rng.uniform(0.9, 1.5) if role == "cross" else rng.uniform(0.7, 1.6)
    if cls == "bicycle":
        return rng.uniform(3.0, 6.0)
    base = lane_speed[role] + rng.normal(0.0, 0.3)
    return max(1.0, base + (0.8 if cls == "motorcycle" else 0.0) - (0.8 if cls in ("bus", "truck") else 0.0))


def _trajectories(plan: _Plan, road: Road, t: np.ndarray) -> Trajectories:
    """Heading and speed from the planned positions; vehicles that turn off continue as free CTRV movers.

    A mover's heading is its direction of motion, held while it stands (before its first move: the
    heading of that move); a mover that never moves keeps its parking heading relative to the road.
    """
    xy = np.stack(plan.xy)
    vel = np.gradient(xy, t, axis=1)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    moving = speed > 0.05
    idx = np.maximum.accumulate(np.where(moving, np.arange(len(t))[None], -1), axis=1)
    idx = np.where(idx < 0, np.argmax(moving, axis=1)[:, None], idx)
    yaw = np.take_along_axis(np.arctan2(vel[..., 1], vel[..., 0]), idx, axis=1)
    never = ~moving.any(axis=1)
    rest = np.interp(_arc_near(road, xy[:, 0]), road.s, road.heading) + np.asarray(plan.heading)
    yaw[never] = rest[never, None]
    traj = Trajectories(t, xy, np.unwrap(yaw, axis=1), np.where(moving, speed, 0.0))
    for i, turn in enumerate(plan.turn):
        if turn is not None:
            traj = _turn_off(traj, i, *turn)
    return traj


def _arc_near(road: Road, xy: np.ndarray) -> np.ndarray:
    """Arc length of the road vertex nearest to each (N, 2) point."""
    d = np.hypot(road.xy[None, :, 0] - xy[:, None, 0], road.xy[None, :, 1] - xy[:, None, 1])
    return road.s[np.argmin(d, axis=1)]


def _turn_off(traj: Trajectories, i: int, start: float, rate: float) -> Trajectories:
    """Replace mover i's path after `start` by a free CTRV turn (4 s at `rate`), then straight driving."""
    k = int(np.searchsorted(traj.t, start))
    rest = traj.t[k:] - traj.t[k]
    if len(rest) < 2:
        return traj
    v = traj.speed[i, k]
    w_cmd = np.where(rest < 4.0, rate, 0.0)[None]
    free = integrate(rest, traj.xy[i, k][None], [traj.yaw[i, k]], [v], np.full((1, len(rest)), v), w_cmd,
                     np.array([2.0]), np.array([3.5]), np.array([2.0]))
    xy, yaw, speed = traj.xy.copy(), traj.yaw.copy(), traj.speed.copy()
    xy[i, k:], yaw[i, k:], speed[i, k:] = free.xy[0], free.yaw[0], free.speed[0]
    return Trajectories(traj.t, xy, yaw, speed)


def _overlaps(xy: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(M, M) whether two movers' footprints ((M, 2) half length/width) ever overlap on the sampled times.

    Box j is taken as its bounding rectangle in box i's frame, which is exact for parallel boxes.
    """
    d = xy[None, :] - xy[:, None]                                  # (M, M, S, 2): j relative to i
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]              # (M, 1, S)
    dx = d[..., 0] * c + d[..., 1] * s
    dy = -d[..., 0] * s + d[..., 1] * c
    rel = yaw[None, :] - yaw[:, None]
    ext_x = np.abs(np.cos(rel)) * half[None, :, None, 0] + np.abs(np.sin(rel)) * half[None, :, None, 1]
    ext_y = np.abs(np.sin(rel)) * half[None, :, None, 0] + np.abs(np.cos(rel)) * half[None, :, None, 1]
    hit = (np.abs(dx) < half[:, None, None, 0] + ext_x) & (np.abs(dy) < half[:, None, None, 1] + ext_y)
    hit = hit.any(axis=2)
    return hit | hit.T


def _accept(fixed: Trajectories, fixed_size: np.ndarray, cand: Trajectories, cand_size: np.ndarray) -> np.ndarray:
    """(C,) greedy choice, in candidate order, of candidates that never overlap a fixed mover or each other."""
    every = slice(None, None, 5)
    xy = np.concatenate([fixed.xy[:, every], cand.xy[:, every]])
    yaw = np.concatenate([fixed.yaw[:, every], cand.yaw[:, every]])
    half = 0.5 * np.concatenate([fixed_size, cand_size])[:, [1, 0]] + 0.15
    hit = _overlaps(xy, yaw, half)
    kept = list(range(len(fixed_size)))
    ok = np.zeros(len(cand_size), dtype=bool)
    for i in range(len(cand_size)):
        if not hit[len(fixed_size) + i, kept].any():
            kept.append(len(fixed_size) + i)
            ok[i] = True
    return ok


def _join(a: Trajectories, b: Trajectories, sel: np.ndarray) -> Trajectories:
    return Trajectories(a.t, np.concatenate([a.xy, b.xy[sel]]), np.concatenate([a.yaw, b.yaw[sel]]),
                        np.concatenate([a.speed, b.speed[sel]]))


def _statics(rng, road: Road, ego: Trajectories, n: int = 10) -> tuple[np.ndarray, tuple[str, ...]]:
    """Barriers and traffic cones at the kerbs (untracked classes, seen only by the 3D detector)."""
    s = np.array([road.arc_of(t, ego) for t in rng.uniform(0.0, ego.t[-1], n)]) + rng.uniform(-10.0, 40.0, n)
    xy, heading = road.place(s, rng.choice([-1.0, 1.0], n) * rng.uniform(9.3, 9.6, n))
    names = tuple(str(x) for x in rng.choice(["barrier", "traffic_cone"], n))
    size = np.array([(2.4, 0.5, 1.0) if name == "barrier" else (0.4, 0.4, 0.9) for name in names])
    rows = np.concatenate([xy, size[:, 2:] / 2, size, (heading + np.pi / 2)[:, None]], axis=1)
    return rows, names


@dataclass
class _Population:
    """Accepted movers so far; row 0 is the ego."""

    movers: Trajectories
    size: np.ndarray
    label: list = field(default_factory=list)
    parked: list = field(default_factory=list)

    def fill(self, rng, road: Road, ego: Trajectories, wanted: list, lane_speed: dict, rounds: int) -> None:
        """Draw `wanted` candidates; re-draw the ones that overlap, up to `rounds` times."""
        for _ in range(rounds):
            if not wanted:
                return
            plan = _plan(rng, road, ego, wanted, lane_speed)
            cand = _trajectories(plan, road, ego.t)
            ok = _accept(self.movers, self.size, cand, np.asarray(plan.size))
            self.movers = _join(self.movers, cand, ok)
            self.size = np.concatenate([self.size, np.asarray(plan.size)[ok]])
            self.label += [plan.label[i] for i in np.flatnonzero(ok)]
            self.parked += [not (cand.speed[i] > 0).any() for i in np.flatnonzero(ok)]
            wanted = [w for w, accepted in zip(wanted, ok) if not accepted]


def make_world(rng: np.random.Generator, duration: float, origin: np.ndarray, heading: float) -> World:
    """One scene: the ego drive plus about 30-40 road users of all 7 classes.

    One road user of every class is placed near the ego first (re-drawn until it fits), then the rest
    of the traffic fills in around them.
    """
    ego = make_ego(rng, duration, origin, heading)
    road = Road.of(ego)
    lane_speed = {"same": rng.uniform(6.0, 10.0), "opp": rng.uniform(6.0, 11.0)}
    pop = _Population(Trajectories(ego.t, ego.xy, ego.yaw, ego.speed), np.array([EGO_SIZE]))
    pop.fill(rng, road, ego, [(c, r, True) for c, r in _REQUIRED], lane_speed, rounds=30)
    pop.fill(rng, road, ego, [(c, r, False) for c, r in _EXTRA], lane_speed, rounds=5)
    movers = Trajectories(ego.t, pop.movers.xy[1:], pop.movers.yaw[1:], pop.movers.speed[1:])
    size = pop.size[1:]
    z = size[:, 2] / 2 + rng.uniform(-0.1, 0.1, len(size))
    statics, names = _statics(rng, road, ego)
    return World(ego, movers, np.asarray(pop.label, dtype=np.int64), size, z,
                 np.asarray(pop.parked, dtype=bool), statics, names)


def visible_fraction(boxes: np.ndarray, origin: np.ndarray, sensor_height: float = 1.84, rays: int = 9) -> np.ndarray:
    """(N,) fraction of each box seen from a sensor at `origin` (xy) and `sensor_height` past the others.

    Rays fan out across each box's angular extent. A nearer box spanning a ray hides the part of the
    target below the sight line over its top; the ray's hidden fraction is the largest such part.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    n = len(b)
    if n == 0:
        return np.zeros(0)
    rel = footprint(b) - origin[:2]                                   # (N, 4, 2)
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    centre = b[:, :2] - origin[:2]
    dist, mid = np.maximum(np.hypot(centre[:, 0], centre[:, 1]), 0.1), np.arctan2(centre[:, 1], centre[:, 0])
    own = wrap_angle(bearing - mid[:, None])
    fan = own.min(1)[:, None] + (own.max(1) - own.min(1))[:, None] * np.linspace(0.05, 0.95, rays)[None]
    ray = mid[:, None] + fan                                           # (N, R)
    span = wrap_angle(bearing[None, None] - ray[:, :, None, None])          # (N, R, N, 4)
    lo, hi = span.min(-1), span.max(-1)
    covers = (lo < 0) & (hi > 0) & (hi - lo < np.pi)
    top = b[:, 2] + b[:, 5] / 2
    sight = sensor_height + (top[None, :] - sensor_height) * dist[:, None] / dist[None, :]   # (target, blocker)
    hidden = np.clip(sight / top[:, None], 0.0, 1.0)
    hidden *= (dist[None, :] < dist[:, None] - 0.5) & ~np.eye(n, dtype=bool)
    return 1.0 - (covers * hidden[:, None, :]).max(-1).mean(1)


