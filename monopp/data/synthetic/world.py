"""The synthetic world: scene parameters, the ego trajectory and the primitives of a sequence.

``_build_world(seed_key, params)`` draws one sequence's world from a seed: the camera poses
(``_trajectory``), the road layout (lanes, markings, curbs), and every primitive (planes first:
sky, road, sidewalk top and the two curb faces; then boxes: buildings, parked and moving cars,
poles) with its label, material, colour, texture parameters and per-frame centre. The label,
instance and motion-state ids, the materials and the colour palettes live here too.

The world
---------
A straight road (world-fixed asphalt texture, dashed and solid lane markings, road-edge
lines) with parking strips; raised sidewalks (top 0.15 m above the road, ``SIDEWALK_HEIGHT``,
with a vertical curb face); building blocks on both sides (boxes with brick or plain walls,
windows and floor bands, at varying set-backs, with gaps) and a second row of taller blocks
seen through the gaps; parked cars (a body box and a cabin box each, yawed by up to 2 deg),
poles; and a sky (no depth). Moving cars drive in the lanes with their own velocity
(oncoming on the left); optionally a "lead car" drives ahead in the ego lane at exactly the
ego speed, near the epipole (the classic failure case of self-supervised depth). Surfaces
farther than ``max_depth`` (z-depth, default 100 m) are not rendered: they count as sky.

Ego-motion: the car drives along the road (+z) at a cruise speed drawn per sequence
(``speed_range``, default 0.6-1.4 m per frame, KITTI-like at 10 Hz), weaving gently in its
lane (lateral sway up to 0.35 m over 60-160 m, hence a smooth yaw and yaw rate), with an
optional block of standstill frames (exactly zero motion) and slow creeping (0.02-0.1 m per
frame), and an optional small pitch/roll oscillation of the camera about its own centre
(the camera centre stays exactly ``camera_height`` above the road in every frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Labels (``LABEL_NAMES``), motion states of a frame step, instance ids of the planes.
SKY, ROAD, SIDEWALK, BUILDING, PARKED_CAR, POLE, MOVING_CAR = range(7)
LABEL_NAMES = ("sky", "road", "sidewalk", "building", "parked_car", "pole", "moving_car")
SIDEWALK_HEIGHT = 0.15
CRUISE, STANDSTILL, CREEP = 0, 1, 2
INSTANCE_SKY, INSTANCE_ROAD, INSTANCE_SIDEWALK, INSTANCE_CURB_LEFT, INSTANCE_CURB_RIGHT = range(5)
FIRST_BOX_INSTANCE = 5

# Materials (one shader each, ``monopp.data.synthetic.shading``), the sun (the Lambertian
# factor of every box face is fixed when the world is built), the value-noise table.
_M_NONE, _M_ROAD, _M_SIDEWALK, _M_CURB, _M_WALL, _M_BODY, _M_CABIN, _M_POLE = range(8)
_SUN = np.array([-0.35, -0.85, 0.40]) / np.linalg.norm([-0.35, -0.85, 0.40])
_AMBIENT, _DIFFUSE = 0.42, 0.58
_NOISE_SIZE = 512
# Noise octaves: (spacing along the coordinate that foreshortens most (world z for road and
# facades), spacing along the other coordinate, amplitude). Elongated octaves keep texture
# detail on the road and facades at grazing angles, where the footprint is long in z.
_OCTAVES = tuple(
    [(0.03 * 2**i, 0.03 * 2**i, min(1.0, (0.5 / (0.03 * 2**i)) ** 0.5)) for i in range(8)]
    + [(0.12 * 2**i, 0.03 * 2**i, 0.7) for i in range(6)]
)

# Colour palettes.
_WALL_COLOURS = np.array(
    [
        [0.78, 0.72, 0.62],
        [0.62, 0.60, 0.62],
        [0.85, 0.84, 0.80],
        [0.70, 0.62, 0.45],
        [0.45, 0.50, 0.56],
        [0.74, 0.66, 0.58],
    ]
)
_BRICK_COLOURS = np.array([[0.62, 0.33, 0.25], [0.52, 0.40, 0.32], [0.70, 0.42, 0.30]])
_CAR_COLOURS = np.array(
    [
        [0.75, 0.08, 0.07],
        [0.10, 0.20, 0.55],
        [0.85, 0.85, 0.85],
        [0.12, 0.12, 0.13],
        [0.55, 0.56, 0.58],
        [0.15, 0.40, 0.20],
        [0.85, 0.65, 0.10],
        [0.35, 0.22, 0.15],
    ]
)


@dataclass(frozen=True)
class _Params:
    num_frames: int = 3
    camera_height: float = 1.65
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    moving_objects: int = 0
    lead_car: bool = False
    speed_range: tuple[float, float] = (0.6, 1.4)
    standstill_fraction: float = 0.0
    creep_fraction: float = 0.0
    oscillation_deg: float = 0.0
    brightness_jitter: float = 0.0
    max_depth: float = 100.0


def _check_params(p: _Params) -> None:
    problems = []
    if p.num_frames < 1:
        problems.append(f"num_frames must be >= 1, got {p.num_frames}")
    if not 0.3 < p.camera_height <= 10.0:
        problems.append(f"camera_height must be in (0.3, 10] m, got {p.camera_height}")
    if not -30.0 < p.pitch_deg < 30.0:
        problems.append(f"pitch_deg must be in (-30, 30), got {p.pitch_deg}")
    if not -30.0 < p.roll_deg < 30.0:
        problems.append(f"roll_deg must be in (-30, 30), got {p.roll_deg}")
    if not 0 <= p.moving_objects <= 100:
        problems.append(f"moving_objects must be in [0, 100], got {p.moving_objects}")
    lo, hi = p.speed_range
    if not 0.0 <= lo <= hi <= 5.0:
        problems.append(f"speed_range must satisfy 0 <= min <= max <= 5, got {p.speed_range}")
    for name in ("standstill_fraction", "creep_fraction"):
        value = getattr(p, name)
        if not 0.0 <= value <= 1.0:
            problems.append(f"{name} must be in [0, 1], got {value}")
    if p.standstill_fraction + p.creep_fraction > 1.0:
        problems.append("standstill_fraction + creep_fraction must be <= 1")
    if not 0.0 <= p.oscillation_deg <= 5.0:
        problems.append(f"oscillation_deg must be in [0, 5], got {p.oscillation_deg}")
    if not 0.0 <= p.brightness_jitter < 1.0:
        problems.append(f"brightness_jitter must be in [0, 1), got {p.brightness_jitter}")
    if not 5.0 <= p.max_depth <= 250.0:
        problems.append(f"max_depth must be in [5, 250] m, got {p.max_depth}")
    if problems:
        raise ValueError("; ".join(problems))


@dataclass
class _World:
    params: _Params
    rotations: np.ndarray  # [F, 3, 3] camera-to-world
    centres: np.ndarray  # [F, 3] camera centres (world)
    normals: np.ndarray  # [F, 3]
    speeds: np.ndarray
    states: np.ndarray
    cruise_speed: float
    gains: np.ndarray
    curb_left: float
    curb_right: float
    markings: np.ndarray  # [M, 6]: x, half width, dashed, period, dash length, phase
    prim_static_centres: np.ndarray  # [P, 3] (frame 0 for moving primitives)
    moving_ids: np.ndarray  # [M] ids of the moving primitives
    moving_centres: np.ndarray  # [F, M, 3]
    prim_half: np.ndarray  # [P, 3]
    prim_cos: np.ndarray  # [P]
    prim_sin: np.ndarray  # [P]
    prim_label: np.ndarray  # [P] uint8
    prim_material: np.ndarray  # [P] int8
    prim_colour: np.ndarray  # [P, 3]
    prim_params: np.ndarray  # [P, 8]
    prim_moving: np.ndarray  # [P] bool
    prim_shade: np.ndarray  # [P, 6] Lambertian factor per face code
    prim_offset: np.ndarray  # [P, 2] noise offsets
    prim_reflectance: np.ndarray  # [P]
    noise: np.ndarray  # [NOISE_SIZE**2]
    octave_offsets: np.ndarray  # [len(_OCTAVES), 2]
    lead_instances: tuple[int, ...]

    @property
    def num_boxes(self) -> int:
        return self.prim_half.shape[0] - FIRST_BOX_INSTANCE

    def centres_at(self, k: int) -> np.ndarray:
        """World centres of every primitive in frame k, [P, 3]."""
        if not len(self.moving_ids):
            return self.prim_static_centres
        out = self.prim_static_centres.copy()
        out[self.moving_ids] = self.moving_centres[k]
        return out


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _PrimitiveList:
    """Collects primitives (planes first, then boxes) while the world is built."""

    def __init__(self) -> None:
        self.centres: list[np.ndarray] = []  # each [F, 3]
        self.half: list[tuple[float, float, float]] = []
        self.yaw: list[float] = []
        self.label: list[int] = []
        self.material: list[int] = []
        self.colour: list[np.ndarray] = []
        self.params: list[np.ndarray] = []
        self.moving: list[bool] = []

    def add(self, centres, half, yaw, label, material, colour, params=None, moving=False):
        self.centres.append(np.asarray(centres, dtype=np.float64))
        self.half.append(tuple(float(h) for h in half))
        self.yaw.append(float(yaw))
        self.label.append(int(label))
        self.material.append(int(material))
        self.colour.append(np.asarray(colour, dtype=np.float64))
        p = np.zeros(8)
        if params is not None:
            p[: len(params)] = params
        self.params.append(p)
        self.moving.append(bool(moving))
        return len(self.label) - 1


def _trajectory(rng: np.random.Generator, p: _Params):
    n_steps = p.num_frames - 1
    cruise = float(rng.uniform(*p.speed_range))
    creep = float(rng.uniform(0.02, 0.1))
    n_stand = int(round(p.standstill_fraction * n_steps))
    n_creep = int(round(p.creep_fraction * n_steps))
    creep_before = int(rng.integers(0, n_creep + 1))
    block = [CREEP] * creep_before + [STANDSTILL] * n_stand + [CREEP] * (n_creep - creep_before)
    length = min(len(block), n_steps)
    start = int(rng.integers(0, n_steps - length + 1))
    states = np.zeros(n_steps, dtype=np.int8)
    states[start : start + length] = block[:length]
    speeds = np.where(states == CRUISE, cruise, np.where(states == CREEP, creep, 0.0))
    dist = np.concatenate([[0.0], np.cumsum(speeds)])
    amp = float(rng.uniform(0.0, 0.35))
    wavelength = float(rng.uniform(60.0, 160.0))
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    osc_len = rng.uniform(6.0, 14.0, size=2)
    osc_phase = rng.uniform(0.0, 2.0 * math.pi, size=2)

    arg = 2.0 * math.pi * dist / wavelength + phase
    lateral = amp * (np.sin(arg) - math.sin(phase))
    yaw = np.arctan(amp * 2.0 * math.pi / wavelength * np.cos(arg))
    pitch = np.full(p.num_frames, p.pitch_deg)
    roll = np.full(p.num_frames, p.roll_deg)
    if p.oscillation_deg > 0:
        pitch = pitch + p.oscillation_deg * np.sin(2 * math.pi * dist / osc_len[0] + osc_phase[0])
        roll = roll + 0.5 * p.oscillation_deg * np.sin(
            2 * math.pi * dist / osc_len[1] + osc_phase[1]
        )
    rotations = np.stack(
        [
            _rot_y(yaw[k]) @ _rot_x(-math.radians(pitch[k])) @ _rot_z(math.radians(roll[k]))
            for k in range(p.num_frames)
        ]
    )
    centres = np.stack([lateral, np.full(p.num_frames, -p.camera_height), dist], axis=1)
    lane_centre = -amp * math.sin(phase)
    return rotations, centres, speeds, states, cruise, dist, lane_centre


def _add_car(prims, rng, centre_frames, length, width, yaw, label, moving):
    """A car = a body box on the road + a cabin box on top; centre_frames: [F, 3] body base."""
    body_h = rng.uniform(0.75, 0.95)
    cabin_h = rng.uniform(0.45, 0.58)
    colour = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] * rng.uniform(0.9, 1.1)
    colour = np.clip(colour, 0.02, 0.95)
    body = centre_frames.copy()
    body[:, 1] = -body_h / 2.0
    shift = -0.08 * length
    cabin = centre_frames.copy()
    cabin[:, 0] += math.sin(yaw) * shift
    cabin[:, 2] += math.cos(yaw) * shift
    cabin[:, 1] = -body_h - cabin_h / 2.0
    ids = (
        prims.add(body, (width / 2, body_h / 2, length / 2), yaw, label, _M_BODY, colour,
                  moving=moving),
        prims.add(cabin, (0.44 * width, cabin_h / 2, 0.27 * length), yaw, label, _M_CABIN,
                  colour, moving=moving),
    )
    return ids


def _build_world(seed_key, p: _Params) -> _World:
    _check_params(p)
    children = np.random.SeedSequence(seed_key).spawn(6)
    rngs = [np.random.default_rng(c) for c in children]
    r_traj, r_road, r_static, r_moving, r_tex, r_light = rngs
    num_frames = p.num_frames
    rotations, centres, speeds, states, cruise, dist, lane_centre = _trajectory(r_traj, p)
    normals = rotations[:, 1, :].copy()

    # Road layout across x.
    lane_w = float(r_road.uniform(3.2, 3.6))
    n_right = int(r_road.integers(1, 3))
    n_left = int(r_road.integers(1, 3))
    ego_lane = int(r_road.integers(0, n_right))
    park_r = 2.2 if r_road.random() < 0.75 else 0.0
    park_l = 2.2 if r_road.random() < 0.75 else 0.0
    walk_r = float(r_road.uniform(2.0, 4.5))
    walk_l = float(r_road.uniform(2.0, 4.5))
    x_mid = lane_centre - (ego_lane + 0.5) * lane_w
    curb_r = x_mid + n_right * lane_w + park_r
    curb_l = x_mid - n_left * lane_w - park_l
    marks = []
    centre_dashed = float(r_road.random() < 0.5)
    marks.append((x_mid, 0.075, centre_dashed, 6.0, 3.0, r_road.uniform(0, 6)))
    for i in range(1, n_right):
        marks.append((x_mid + i * lane_w, 0.065, 1.0, 9.0, 3.0, r_road.uniform(0, 9)))
    for i in range(1, n_left):
        marks.append((x_mid - i * lane_w, 0.065, 1.0, 9.0, 3.0, r_road.uniform(0, 9)))
    marks.append((x_mid + n_right * lane_w - 0.1, 0.075, 0.0, 1.0, 1.0, 0.0))
    marks.append((x_mid - n_left * lane_w + 0.1, 0.075, 0.0, 1.0, 1.0, 0.0))
    markings = np.array(marks, dtype=np.float64)

    prims = _PrimitiveList()
    zero = np.zeros((num_frames, 3))
    big = (1e9, 1e9, 1e9)
    prims.add(zero, big, 0.0, SKY, _M_NONE, (0, 0, 0))
    prims.add(zero, big, 0.0, ROAD, _M_ROAD, (0.30, 0.30, 0.31))
    prims.add(zero, big, 0.0, SIDEWALK, _M_SIDEWALK, (0.56, 0.54, 0.51))
    prims.add(zero, big, 0.0, SIDEWALK, _M_CURB, (0.64, 0.64, 0.62))
    prims.add(zero, big, 0.0, SIDEWALK, _M_CURB, (0.64, 0.64, 0.62))

    z_lo = -45.0
    z_hi = float(dist[-1]) + p.max_depth + 10.0
    r = r_static

    def static(c):
        return np.asarray(c, dtype=np.float64)[None, :].copy()  # one row: not moving

    for side in (1.0, -1.0):
        curb = curb_r if side > 0 else curb_l
        walk = walk_r if side > 0 else walk_l
        park = park_r if side > 0 else park_l
        front = curb + side * walk
        # Front row of buildings.
        z = z_lo - r.uniform(0.0, 10.0)
        while z < z_hi:
            length = r.uniform(8.0, 30.0)
            setback = r.uniform(0.0, 3.5)
            bh = r.uniform(6.0, 22.0)
            depth = 12.0
            x_near = front + side * setback
            cx = x_near + side * depth / 2
            brick = r.random() < 0.35
            palette = _BRICK_COLOURS if brick else _WALL_COLOURS
            colour = np.clip(palette[r.integers(len(palette))] * r.uniform(0.9, 1.1, 3), 0, 1)
            bay = r.uniform(2.4, 3.6)
            params = (bay, r.uniform(1.0, min(1.7, bay - 0.6)), r.uniform(3.0, 3.6),
                      r.uniform(1.2, 1.7), r.uniform(0.8, 1.0), float(brick), r.uniform(0, bay))
            prims.add(static((cx, -SIDEWALK_HEIGHT - bh / 2, z + length / 2)),
                      (depth / 2, bh / 2, length / 2), 0.0, BUILDING, _M_WALL, colour, params)
            z += length + (r.uniform(3.0, 14.0) if r.random() < 0.3 else 0.0)
        # Back row, seen through the gaps.
        z = z_lo - r.uniform(0.0, 10.0)
        while z < z_hi:
            length = r.uniform(15.0, 40.0)
            bh = r.uniform(10.0, 30.0)
            depth = 15.0
            cx = front + side * (r.uniform(18.0, 28.0) + depth / 2)
            colour = np.clip(_WALL_COLOURS[r.integers(len(_WALL_COLOURS))]
                             * r.uniform(0.85, 1.05, 3), 0, 1)
            bay = r.uniform(2.6, 3.6)
            params = (bay, r.uniform(1.0, min(1.7, bay - 0.6)), r.uniform(3.0, 3.6),
                      r.uniform(1.2, 1.7), r.uniform(0.8, 1.0), 0.0, r.uniform(0, bay))
            prims.add(static((cx, -SIDEWALK_HEIGHT - bh / 2, z + length / 2)),
                      (depth / 2, bh / 2, length / 2), 0.0, BUILDING, _M_WALL, colour, params)
            z += length + r.uniform(0.0, 6.0)
        # Parked cars.
        if park > 0:
            z = z_lo + r.uniform(0.0, 5.0)
            while z < z_hi:
                if r.random() < 0.3:
                    z += r.uniform(3.0, 12.0)
                    continue
                length = r.uniform(3.8, 4.8)
                width = r.uniform(1.7, 1.9)
                yaw = math.radians(r.uniform(-2.0, 2.0))
                xc = curb - side * park / 2 + r.uniform(-0.1, 0.1)
                _add_car(prims, r, static((xc, 0.0, z + length / 2)), length, width, yaw,
                         PARKED_CAR, False)
                z += length + r.uniform(0.6, 3.0)
        # Poles on the sidewalk.
        z = z_lo + r.uniform(0.0, 20.0)
        while z < z_hi:
            ph = r.uniform(5.0, 8.0)
            xc = curb + side * r.uniform(0.4, 0.7)
            grey = np.clip(np.array([0.45, 0.46, 0.48]) * r.uniform(0.8, 1.2), 0, 1)
            prims.add(static((xc, -SIDEWALK_HEIGHT - ph / 2, z)), (0.11, ph / 2, 0.11), 0.0,
                      POLE, _M_POLE, grey)
            z += r.uniform(18.0, 40.0)

    # Moving cars: one velocity per lane (so cars of a lane never collide), none in the ego
    # lane except the optional lead car, which keeps a fixed gap at exactly the ego speed.
    rm = r_moving
    lanes = []
    for i in range(n_right):
        v = rm.uniform(0.4, 1.6)
        if i != ego_lane:
            lanes.append((x_mid + (i + 0.5) * lane_w, v))
    for i in range(n_left):
        v = -rm.uniform(0.6, 1.6)
        lanes.append((x_mid - (i + 0.5) * lane_w, v))
    frames = np.arange(num_frames, dtype=np.float64)
    lead_gap = rm.uniform(10.0, 22.0)
    lead_len = rm.uniform(3.8, 4.6)
    lead_width = rm.uniform(1.7, 1.85)
    lead_seed = int(rm.integers(2**31))
    lead_instances: tuple[int, ...] = ()
    if p.lead_car:
        c = np.zeros((num_frames, 3))
        c[:, 0] = lane_centre
        c[:, 2] = dist + lead_gap + lead_len / 2
        ids = _add_car(prims, np.random.default_rng(lead_seed), c, lead_len, lead_width, 0.0,
                       MOVING_CAR, True)
        lead_instances = tuple(ids)
    placed: list[tuple[int, float, float]] = []  # (lane, z0, length)
    for _ in range(p.moving_objects):
        length = rm.uniform(3.8, 4.8)
        width = rm.uniform(1.7, 1.9)
        car_seed = int(rm.integers(2**31))
        for _attempt in range(20):
            if not lanes:
                break
            lane = int(rm.integers(len(lanes)))
            k_star = int(rm.integers(num_frames))
            rel = rm.uniform(-5.0, 60.0)
            x_lane, v = lanes[lane]
            z0 = dist[k_star] + rel - v * k_star
            if all(abs(z0 - zo) > (length + lo) / 2 + 4.0 for la, zo, lo in placed if la == lane):
                placed.append((lane, z0, length))
                c = np.zeros((num_frames, 3))
                c[:, 0] = x_lane
                c[:, 2] = z0 + v * frames
                _add_car(prims, np.random.default_rng(car_seed), c, length, width, 0.0,
                         MOVING_CAR, True)
                break

    num_prims = len(prims.label)
    prim_static = np.stack([c[0] for c in prims.centres])  # [P, 3]
    moving_ids = np.flatnonzero(prims.moving)
    moving_centres = np.stack([prims.centres[i] for i in moving_ids], axis=1) if len(
        moving_ids) else np.zeros((num_frames, 0, 3))
    prim_yaw = np.array(prims.yaw)
    prim_cos, prim_sin = np.cos(prim_yaw), np.sin(prim_yaw)
    # Lambertian factor per face code (axis * 2 + (outward normal along +axis)).
    shade = np.empty((num_prims, 6))
    for axis in range(3):
        for positive in (0, 1):
            n_local = np.zeros((num_prims, 3))
            n_local[:, axis] = 1.0 if positive else -1.0
            n_world = np.stack(
                [prim_cos * n_local[:, 0] + prim_sin * n_local[:, 2], n_local[:, 1],
                 -prim_sin * n_local[:, 0] + prim_cos * n_local[:, 2]], axis=1)
            shade[:, axis * 2 + positive] = _AMBIENT + _DIFFUSE * np.maximum(n_world @ _SUN, 0)
    colour = np.array(prims.colour)
    reflectance = np.clip(colour @ np.array([0.3, 0.59, 0.11]), 0.0, 1.0)
    reflectance[0] = 0.0
    noise = r_tex.random(_NOISE_SIZE * _NOISE_SIZE)
    octave_offsets = r_tex.uniform(0, _NOISE_SIZE, size=(len(_OCTAVES), 2))
    prim_offset = r_tex.uniform(0, _NOISE_SIZE, size=(num_prims, 2))
    if p.brightness_jitter > 0:
        gains = 1.0 + r_light.uniform(-p.brightness_jitter, p.brightness_jitter, num_frames)
    else:
        gains = np.ones(num_frames)
    return _World(
        params=p,
        rotations=rotations,
        centres=centres,
        normals=normals,
        speeds=speeds,
        states=states,
        cruise_speed=cruise,
        gains=gains,
        curb_left=curb_l,
        curb_right=curb_r,
        markings=markings,
        prim_static_centres=prim_static,
        moving_ids=moving_ids,
        moving_centres=moving_centres,
        prim_half=np.array(prims.half),
        prim_cos=prim_cos,
        prim_sin=prim_sin,
        prim_label=np.array(prims.label, dtype=np.uint8),
        prim_material=np.array(prims.material, dtype=np.int8),
        prim_colour=colour,
        prim_params=np.array(prims.params),
        prim_moving=np.array(prims.moving, dtype=bool),
        prim_shade=shade,
        prim_offset=prim_offset,
        prim_reflectance=reflectance,
        noise=noise,
        octave_offsets=octave_offsets,
        lead_instances=lead_instances,
    )
