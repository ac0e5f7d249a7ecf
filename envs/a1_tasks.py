"""A1-disabled tasks: obstacle layouts, the ground under the robot, rewards and falls (numpy only).

The five tasks of the PEAC paper's A1-disabled benchmark (after Zhuang et al. 2023, "Robot Parkour
Learning"), rebuilt for MuJoCo. The robot starts at the origin facing +x and moves along a track in
+x; obstacles stand across the track at x positions drawn per episode. This module is data and maths;
:mod:`envs.a1` builds the MuJoCo scene from a :class:`Layout` and calls :func:`reward` / :func:`fell`.

Obstacles (sizes in metres, every one drawn uniformly per obstacle and episode; ``K = NUM_OBSTACLES``
obstacles per episode, the first at x ~ U[FIRST_X], each next one U[SPACING] further on):

===========  =========================================================================================
task         terrain
===========  =========================================================================================
run          flat ground, no obstacle (the issue: "run on flat ground at a target speed")
climb        steps (boxes on the floor) of height U[0.10, 0.25] (the issue), length U[0.8, 1.2]
leap         gaps of width U[0.2, 0.5] (the issue) between platforms (thin slabs, tops at z = 0) over
             a pit (the floor plane at z = -PIT_DEPTH = -0.5)
crawl        bars across the track whose underside is U[0.25, 0.30] above the floor (the issue),
             0.10 thick, U[0.1, 0.3] deep along x
tilt         a slot between two parallel walls rolled by +-U[0.3, 0.5] rad about x (random side),
             slot width (perpendicular to the walls) U[0.30, 0.36], walls U[0.6, 1.0] long. The issue
             names no range for tilt; these are chosen so that the A1 (0.29 m wide with its hips)
             fits only when it rolls its trunk with the walls. Not verified with a trained policy.
pretrain     flat ground with K obstacles, each a step, a bar or a slot, chosen uniformly (the
             reward-free pre-training terrain; no gaps, as the issue says "flat ground")
===========  =========================================================================================

Every obstacle is 3 m wide across the track (|y| <= 1.5), so walking around it is a detour that the
reward's lateral factor punishes.

Reward (every task, per 50 Hz control step, in [0, 1]; ``v*`` is the task's target speed)::

    r = exp(-((v_x - v*) / (0.5 v*))^2)        forward speed of the trunk along the track (world x)
        * (1 + cos(yaw)) / 2                   heading along +x (yaw of the trunk's x axis)
        * exp(-(y / 1.0)^2)                    staying on the track's centre line (world y)
        * (1 - 0.2 * mean_j (tau_j / tau_max)^2)   effort of the 12 actuators (tau_max = 33.5 N m)

This is the forward-tracking part of Robot Parkour Learning's reward (its -|v_x - v*| term, its
lateral and yaw terms and its energy term) reshaped into a bounded product, so that every step is
worth at least 0 and ending an episode early (a fall) never pays. Target speeds: run 1.0, climb 0.5,
leap 0.8, crawl 0.4, tilt 0.4 m/s (chosen here; the Isaac Gym code is not public in the PEAC release).

Falls (``terminated=True``), checked after every control step:

* tilt: the angle between the trunk's z axis and the world z axis exceeds ``MAX_TILT`` (1.0 rad),
* height: the trunk's centre is less than ``MIN_HEIGHT`` (0.12 m) above the ground under it
  (:func:`ground_height`: the floor, a step's top, a platform's top, or the pit's floor in a gap),
* pit: the trunk's centre is below ``PIT_FALL_Z`` (-0.1 m): it fell into a gap.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Dict, List, Mapping, Optional, Tuple

import numpy as np

TASKS: Tuple[str, ...] = ("run", "climb", "leap", "crawl", "tilt")
PRETRAIN_TERRAIN = "pretrain"
TERRAINS: Tuple[str, ...] = TASKS + (PRETRAIN_TERRAIN,)

TARGET_SPEED: Mapping[str, float] = {"run": 1.0, "climb": 0.5, "leap": 0.8, "crawl": 0.4,
                                     "tilt": 0.4}

# --- obstacle ranges (metres / radians): (low, high) of a uniform draw ---
STEP_HEIGHT = (0.10, 0.25)
STEP_LENGTH = (0.8, 1.2)
GAP_WIDTH = (0.2, 0.5)
BAR_CLEARANCE = (0.25, 0.30)
BAR_DEPTH = (0.1, 0.3)
BAR_THICKNESS = 0.10
SLOT_ROLL = (0.3, 0.5)
SLOT_WIDTH = (0.30, 0.36)
SLOT_LENGTH = (0.6, 1.0)
WALL_THICKNESS = 1.2          # each wall's extent away from the slot
WALL_SPAN = (-0.2, 0.8)       # each wall's extent along the slot's (rolled) up axis
TRACK_HALF_WIDTH = 1.5        # obstacles span |y| <= 1.5
NUM_OBSTACLES = 4
FIRST_X = (1.5, 2.5)
SPACING = (3.0, 4.5)
PIT_DEPTH = 0.5
PLATFORM_THICKNESS = 0.05     # thin slabs over the pit, so that a gap shows the dark pit floor
PLATFORM_START = -5.0         # the first platform of the leap task starts here
TRACK_END = 40.0              # the last platform ends here (20 s at 2 m/s)

MAX_BOXES = 2 * NUM_OBSTACLES  # box slots in the scene (a slot needs two walls)

MAX_TILT = 1.0
MIN_HEIGHT = 0.12
PIT_FALL_Z = -0.1
TAU_MAX = 33.5


@dataclass(frozen=True)
class Box:
    """One static box of the terrain, world frame: centre, half sizes, roll about the x axis (rad)."""
    kind: str                         # "step" | "platform" | "bar" | "wall"
    pos: Tuple[float, float, float]
    half: Tuple[float, float, float]
    roll: float = 0.0

    @property
    def supports(self) -> bool:
        """Whether the robot can stand on its top (it counts as ground)."""
        return self.kind in ("step", "platform")

    @property
    def top(self) -> float:
        return self.pos[2] + self.half[2]


@dataclass(frozen=True)
class Layout:
    """The terrain of one episode: the floor height and up to ``MAX_BOXES`` boxes."""
    terrain: str
    floor_z: float
    boxes: Tuple[Box, ...]
    obstacles: Tuple[Dict[str, float], ...]   # the drawn sizes, one dict per obstacle (for tests/logs)


def _u(rng: np.random.Generator, lo_hi) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _obstacle_xs(rng: np.random.Generator) -> List[float]:
    xs = [_u(rng, FIRST_X)]
    for _ in range(NUM_OBSTACLES - 1):
        xs.append(xs[-1] + _u(rng, SPACING))
    return xs


def _step(rng, x) -> Tuple[List[Box], Dict[str, float]]:
    h, length = _u(rng, STEP_HEIGHT), _u(rng, STEP_LENGTH)
    box = Box("step", (x + length / 2, 0.0, h / 2), (length / 2, TRACK_HALF_WIDTH, h / 2))
    return [box], {"kind": "step", "x": x, "height": h, "length": length}


def _bar(rng, x) -> Tuple[List[Box], Dict[str, float]]:
    c, depth = _u(rng, BAR_CLEARANCE), _u(rng, BAR_DEPTH)
    box = Box("bar", (x + depth / 2, 0.0, c + BAR_THICKNESS / 2),
              (depth / 2, TRACK_HALF_WIDTH, BAR_THICKNESS / 2))
    return [box], {"kind": "bar", "x": x, "clearance": c, "depth": depth}


def slot_walls(x: float, length: float, width: float, roll: float) -> List[Box]:
    """Two walls rolled by ``roll`` about x, with a slot of perpendicular ``width`` between them.

    The slot's centre plane passes through the line (y=0, z=0) along x. In the (y, z) plane the
    rolled up axis is u = (-sin roll, cos roll) and the normal n = (cos roll, sin roll); wall s (s = +1,
    -1) has its centre at s * n * (width/2 + T/2) + u * (a + b) / 2 for the span [a, b] = WALL_SPAN.
    """
    u = np.array([-np.sin(roll), np.cos(roll)])
    n = np.array([np.cos(roll), np.sin(roll)])
    a, b = WALL_SPAN
    boxes = []
    for s in (1.0, -1.0):
        c = s * n * (width / 2 + WALL_THICKNESS / 2) + u * (a + b) / 2
        boxes.append(Box("wall", (x + length / 2, float(c[0]), float(c[1])),
                         (length / 2, WALL_THICKNESS / 2, (b - a) / 2), roll))
    return boxes


def _slot(rng, x) -> Tuple[List[Box], Dict[str, float]]:
    length, width = _u(rng, SLOT_LENGTH), _u(rng, SLOT_WIDTH)
    roll = _u(rng, SLOT_ROLL) * (1.0 if rng.random() < 0.5 else -1.0)
    return slot_walls(x, length, width, roll), {"kind": "slot", "x": x, "width": width,
                                                 "roll": roll, "length": length}


def _gaps(rng) -> Tuple[List[Box], List[Dict[str, float]]]:
    """Platforms (slabs with tops at z = 0, over the pit) separated by the drawn gaps."""
    edges, obstacles = [PLATFORM_START], []
    for x in _obstacle_xs(rng):
        g = _u(rng, GAP_WIDTH)
        edges += [x, x + g]
        obstacles.append({"kind": "gap", "x": x, "width": g})
    edges.append(TRACK_END)
    boxes = []
    for x0, x1 in zip(edges[0::2], edges[1::2]):
        boxes.append(Box("platform", ((x0 + x1) / 2, 0.0, -PLATFORM_THICKNESS / 2),
                         ((x1 - x0) / 2, TRACK_HALF_WIDTH, PLATFORM_THICKNESS / 2)))
    return boxes, obstacles


_MAKERS = {"climb": _step, "crawl": _bar, "tilt": _slot}


def sample_layout(terrain: str, rng: np.random.Generator) -> Layout:
    """Draws one episode's terrain (see the module doc for the ranges)."""
    if terrain not in TERRAINS:
        raise ValueError(f"unknown A1 terrain {terrain!r}; valid terrains: {list(TERRAINS)}")
    if terrain == "run":
        return Layout(terrain, 0.0, (), ())
    if terrain == "leap":
        boxes, obstacles = _gaps(rng)
        return Layout(terrain, -PIT_DEPTH, tuple(boxes), tuple(obstacles))
    boxes, obstacles = [], []
    for x in _obstacle_xs(rng):
        kind = terrain if terrain != PRETRAIN_TERRAIN else ("climb", "crawl", "tilt")[rng.integers(3)]
        b, o = _MAKERS[kind](rng, x)
        boxes += b
        obstacles.append(o)
    assert len(boxes) <= MAX_BOXES
    return Layout(terrain, 0.0, tuple(boxes), tuple(obstacles))


def ground_height(layout: Layout, x: float, y: float) -> float:
    """Height of the ground under (x, y): the highest supporting box top there, else the floor."""
    h = layout.floor_z
    for b in layout.boxes:
        if b.supports and abs(x - b.pos[0]) <= b.half[0] and abs(y - b.pos[1]) <= b.half[1]:
            h = max(h, b.top)
    return h


# ---------------------------------------------------------------------------------------------
# Reward and falls
# ---------------------------------------------------------------------------------------------
def yaw_of(xmat: np.ndarray) -> float:
    """Yaw (rad) of a body's x axis projected on the ground; ``xmat`` is its (3, 3) or (9,) rotation."""
    r = np.asarray(xmat, np.float64).reshape(3, 3)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def tilt_of(xmat: np.ndarray) -> float:
    """Angle (rad) between a body's z axis and the world z axis."""
    r = np.asarray(xmat, np.float64).reshape(3, 3)
    return float(np.arccos(np.clip(r[2, 2], -1.0, 1.0)))


def reward_terms(task: str, vx: float, y: float, yaw: float, tau: np.ndarray) -> Dict[str, float]:
    """The reward's factors (module doc); ``vx`` world-frame trunk speed, ``tau`` (12,) N m."""
    if task not in TARGET_SPEED:
        raise ValueError(f"unknown A1 task {task!r}; valid tasks: {list(TASKS)}")
    v = TARGET_SPEED[task]
    tau = np.asarray(tau, np.float64)
    terms = {
        "speed": float(np.exp(-((vx - v) / (0.5 * v)) ** 2)),
        "heading": float((1.0 + np.cos(yaw)) / 2.0),
        "centre": float(np.exp(-(y / 1.0) ** 2)),
        "effort": float(1.0 - 0.2 * np.mean(np.clip(tau / TAU_MAX, -1.0, 1.0) ** 2)),
    }
    return terms


def reward(task: str, vx: float, y: float, yaw: float, tau: np.ndarray) -> float:
    """r = speed * heading * centre * effort, in [0, 1] (module doc)."""
    t = reward_terms(task, vx, y, yaw, tau)
    return t["speed"] * t["heading"] * t["centre"] * t["effort"]


def fell(layout: Layout, pos: np.ndarray, xmat: np.ndarray) -> Optional[str]:
    """Why the robot fell ("tilt" | "height" | "pit"), or None. ``pos``: trunk centre (3,)."""
    x, y, z = (float(v) for v in pos)
    if tilt_of(xmat) > MAX_TILT:
        return "tilt"
    if z < PIT_FALL_Z:
        return "pit"
    if z - ground_height(layout, x, y) < MIN_HEIGHT:
        return "height"
    return None


# =============================================================================================
# Barrier tracks: the reference's terrain, reward terms, terminations and curriculum
# =============================================================================================
# Robot Parkour Learning (github:ZiwenZhuang/parkour at 96317ac; paths under legged_gym/legged_gym/:
# utils/terrain/barrier_track.py, envs/a1/a1_*_config.py, envs/base/legged_robot*.py), rebuilt in numpy
# for the batched env (envs/a1_batch.py). Every choice where MuJoCo or numpy cannot do what Isaac Gym
# does is listed in docs/a1.md ("Nearest forms"). Units: m, rad, s; world frame as the reference's:
# the track grid starts at (BORDER, BORDER), row r (the level) spans x in [BORDER + r L, BORDER +
# (r + 1) L) for a track of length L, column c spans y in [BORDER + c W, BORDER + (c + 1) W).

HSCALE = 0.025                # m between height samples (terrain.horizontal_scale)
BORDER = 5.0                  # m of border around the grid (terrain.border_size)
TRACK_WIDTH = 1.6             # m (BarrierTrack_kwargs.track_width)
EDGE_THICKNESS = (0.04, 0.2)  # m, per track: the strips along the track's sides (wall_thickness)
EDGE_HEIGHT = -0.05           # m: the strips are lowered (wall_height)
NUM_LEVELS = 20               # terrain.num_rows: levels of the curriculum
NUM_TRACKS = 50               # terrain.num_cols: tracks per level
PERLIN_FREQUENCY = 10         # TerrainPerlin_kwargs: lattice cells per metre, 2 octaves, lacunarity 2,
PERLIN_OCTAVES, PERLIN_LACUNARITY, PERLIN_GAIN = 2, 2.0, 0.25   # gain 0.25
OBSTACLE_IDS: Mapping[str, int] = {"tilt": 1, "crawl": 2, "jump": 3, "leap": 4}   # track_options_id_dict
NUM_OBSTACLE_KINDS = 4        # max_track_options: the one-hot of the oracle observation has 5 entries
ENGAGING_NEXT = 1.2           # m: engaging_next_threshold
LEAP_HEIGHT = 0.2             # m: the leap's expected height over the gap (its penetration test)
SIGMA = 0.25                  # tracking_sigma
EPISODE_SECONDS = 20.0
COMMAND_SECONDS = 10.0        # commands.resampling_time
MIN_COMMAND = 0.2             # smaller |v_xy| commands are set to 0


@dataclass(frozen=True)
class TrackTask:
    """One task of the reference (an ``a1_*_config.py``): its barrier track, command, reward,
    terminations and curriculum. ``obstacle`` None: the track is one Perlin block (``a1_field``)."""
    name: str
    reference: str                       # the reference's task name
    obstacle: Optional[str]
    block_length: float
    n_obstacles: int
    curriculum: bool
    virtual: bool                        # the obstacle is seen, penalised, but not collidable
    zscale: Tuple[float, float]          # Perlin amplitude range (a constant: lo == hi)
    no_perlin: float                     # a drawn amplitude below this is set to 0
    command_x: Tuple[float, float]
    scales: Mapping[str, float]          # reward scales before x dt
    soft_dof_pos_limit: float
    roll: Mapping[int, float]            # termination thresholds by stepped obstacle id (0: none);
    pitch: Mapping[int, float]           # an id not listed is not checked there
    z_low: Mapping[int, float]
    z_high: float
    out_of_track: bool
    init_z: float
    init_rot: Optional[Tuple[float, float]]     # roll and pitch range at reset
    com_z: Tuple[float, float]
    max_init_level: int
    pen_thresholds: Tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)   # virtual curriculum
    params: Mapping[str, tuple] = None   # the obstacle's ranges (see obstacle_block)

    @property
    def n_blocks(self) -> int:
        return self.n_obstacles + 1

    @property
    def length(self) -> float:
        return self.block_length * self.n_blocks


_BASE_SCALES = {"tracking_ang_vel": 0.05, "world_vel_l2norm": -1.0, "alive": 2.0,
                "exceed_dof_pos_limits": -0.1, "exceed_torque_limits_i": -0.2}


def _scales(**kw) -> Mapping[str, float]:
    return MappingProxyType({**_BASE_SCALES, **kw})


_ROLL = {0: 0.8, OBSTACLE_IDS["tilt"]: 1.5}                       # roll_kwargs (field)
_PITCH = {0: 1.6, OBSTACLE_IDS["jump"]: 1.6, OBSTACLE_IDS["leap"]: 1.5}   # pitch_kwargs (field)

TRACK_TASKS: Mapping[str, TrackTask] = MappingProxyType({
    "run": TrackTask(
        "run", "a1_field", None, 2.0, 0, curriculum=False, virtual=False, zscale=(0.08, 0.15),
        no_perlin=0.1, command_x=(-1.0, 1.0), scales=_scales(legs_energy_substeps=-2e-5),
        soft_dof_pos_limit=0.01, roll=_ROLL, pitch=_PITCH, z_low={0: 0.15}, z_high=1.5,
        out_of_track=False, init_z=0.42, init_rot=None, com_z=(-0.05, 0.05),
        max_init_level=NUM_LEVELS - 1, params={}),
    "climb": TrackTask(
        "climb", "a1_jump", "jump", 1.6, 3, curriculum=True, virtual=False, zscale=(0.05, 0.15),
        no_perlin=0.12, command_x=(0.8, 1.5),
        scales=_scales(tracking_ang_vel=0.1, legs_energy_substeps=-1e-6, penetrate_depth=-1e-2,
                       penetrate_volume=-1e-2),
        soft_dof_pos_limit=0.8, roll=_ROLL, pitch=_PITCH, z_low={0: -1.0}, z_high=1.5,
        out_of_track=True, init_z=0.45, init_rot=(-0.1, 0.1), com_z=(-0.1, 0.1), max_init_level=2,
        params={"height": (0.2, 0.6), "depth": (0.1, 0.2)}),
    "leap": TrackTask(
        "leap", "a1_leap", "leap", 2.0, 1, curriculum=True, virtual=False, zscale=(0.05, 0.1),
        no_perlin=0.06, command_x=(1.0, 1.5),
        scales=_scales(legs_energy_substeps=-1e-6, penetrate_depth=-4e-3, penetrate_volume=-4e-3),
        soft_dof_pos_limit=0.01, roll={0: 0.4, OBSTACLE_IDS["tilt"]: 1.5, OBSTACLE_IDS["leap"]: 0.4},
        pitch=_PITCH, z_low={0: 0.15}, z_high=2.0, out_of_track=True, init_z=0.42, init_rot=None,
        com_z=(-0.05, 0.05), max_init_level=2, params={"length": (0.2, 1.0), "depth": (0.4, 0.8)}),
    "crawl": TrackTask(
        "crawl", "a1_crawl", "crawl", 1.6, 1, curriculum=True, virtual=True, zscale=(0.1, 0.1),
        no_perlin=0.1, command_x=(0.3, 0.8),
        scales=_scales(legs_energy_substeps=-2e-5, penetrate_depth=-6e-2, penetrate_volume=-6e-2),
        soft_dof_pos_limit=0.01, roll=_ROLL, pitch=_PITCH, z_low={0: 0.15}, z_high=1.5,
        out_of_track=True, init_z=0.42, init_rot=None, com_z=(-0.05, 0.05), max_init_level=2,
        pen_thresholds=(1500.0, 10000.0, 10.0, 400.0),
        params={"height": (0.25, 0.5), "depth": (0.1, 0.6), "wall_height": (0.6,)}),
    "tilt": TrackTask(
        "tilt", "a1_tilt", "tilt", 2.0, 1, curriculum=True, virtual=False, zscale=(0.05, 0.1),
        no_perlin=0.06, command_x=(0.3, 0.6),
        scales=_scales(legs_energy_substeps=-1e-5, penetrate_depth=-3e-3, penetrate_volume=-3e-3),
        soft_dof_pos_limit=0.01, roll=_ROLL, pitch=_PITCH, z_low={0: 0.15}, z_high=1.5,
        out_of_track=True, init_z=0.42, init_rot=None, com_z=(-0.05, 0.05), max_init_level=2,
        params={"width": (0.24, 0.4), "depth": (0.4, 1.0), "wall_height": (0.5,)}),
})
# Reward-free pre-training runs on the run task's track (docs/a1.md says why).
PRETRAIN_TRACK = "run"


def perlin_noise(shape: Tuple[int, int], res: Tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Gradient (Perlin) noise in [0, 1] on a (shape) grid with (res) lattice cells (shape divisible
    by res), quintic fade: the reference's ``generate_perlin_noise_2d`` construction."""
    if shape[0] % res[0] or shape[1] % res[1]:
        raise ValueError(f"perlin shape {shape} is not a multiple of the lattice {res}")
    d = (shape[0] // res[0], shape[1] // res[1])
    u = ((np.arange(shape[0]) % d[0]) / d[0])[:, None]          # position inside the lattice cell
    v = ((np.arange(shape[1]) % d[1]) / d[1])[None, :]
    fu, fv = (6 * t ** 5 - 15 * t ** 4 + 10 * t ** 3 for t in (u, v))   # quintic fade
    angles = 2 * np.pi * rng.random((res[0] + 1, res[1] + 1))
    ci = (np.arange(shape[0]) // d[0])[:, None]                 # the sample's lattice cell
    cj = (np.arange(shape[1]) // d[1])[None, :]
    gx, gy = np.cos(angles), np.sin(angles)

    def ramp(di, dj):
        return (u - di) * gx[ci + di, cj + dj] + (v - dj) * gy[ci + di, cj + dj]

    n0 = ramp(0, 0) * (1 - fu) + fu * ramp(1, 0)
    n1 = ramp(0, 1) * (1 - fu) + fu * ramp(1, 1)
    return np.sqrt(2) * ((1 - fv) * n0 + fv * n1) * 0.5 + 0.5


def fractal_noise(size: Tuple[float, float], shape: Tuple[int, int], zscale: float,
                  rng: np.random.Generator) -> np.ndarray:
    """The reference's fractal Perlin noise (2 octaves, lacunarity 2, gain 0.25) of amplitude zscale
    over a (size) m area sampled on (shape)."""
    res = [int(PERLIN_FREQUENCY * size[0]), int(PERLIN_FREQUENCY * size[1])]
    out, amp = np.zeros(shape), 1.0
    for _ in range(PERLIN_OCTAVES):
        out += amp * perlin_noise(shape, tuple(res), rng) * zscale
        amp *= PERLIN_GAIN
        res = [int(PERLIN_LACUNARITY * r) for r in res]
    return out


def level_difficulty(task: TrackTask, level: int, levels: int = NUM_LEVELS) -> Optional[float]:
    """d = level / (levels - 1) with the curriculum, None without (the obstacle is then drawn)."""
    if not task.curriculum:
        return None
    return level / (levels - 1) if levels > 1 else 0.0


def _lerp(lo_hi, d, rng, reverse=False) -> float:
    lo, hi = lo_hi
    if d is None:
        return float(rng.uniform(lo, hi))
    return float(d * lo + (1 - d) * hi) if reverse else float((1 - d) * lo + d * hi)


def obstacle_block(task: TrackTask, template: np.ndarray, noise: np.ndarray, edge_px: int,
                   d: Optional[float], rng: np.random.Generator):
    """One obstacle block (barrier_track.py get_<kind>_track): heights relative to the block's start
    (block_res), its info (depth, critical parameter), the height offset it gives the next block, and
    the crawl bar (x0, x1, z_bottom, z_top relative to the block) or None.

    Sizes as functions of the difficulty d (None: drawn): jump h = (1-d) 0.2 + d 0.6 (its depth is
    the range's minimum on a solid track); leap length (1-d) 0.2 + d 1.0, depth U[0.4, 0.8]; crawl
    bar bottom d 0.25 + (1-d) 0.5, depth U[0.1, 0.6], 0.6 high; tilt gap d 0.24 + (1-d) 0.4, walls
    U[0.4, 1.0] long and 0.5 high."""
    p, kind = task.params, task.obstacle
    hf = template + noise
    w = edge_px                    # the obstacle spans the track inside the edge strips
    bar, offset = None, 0.0
    if kind == "jump":
        depth = min(p["depth"]) if not task.virtual else float(rng.uniform(*p["depth"]))
        h = _lerp(p["height"], d, rng)
        if not task.virtual:
            hf[1:, w:-w] += h
        info, offset = (depth, h), (h if not task.virtual else 0.0)
    elif kind == "leap":
        depth = float(rng.uniform(*p["depth"]))
        length = _lerp(p["length"], d, rng)
        hf[1:int(length / HSCALE) + 1, max(0, w - 1):min(-1, -w + 1)] -= depth
        info = (length, depth)
    elif kind == "tilt":
        depth = float(rng.uniform(*p["depth"]))
        width = _lerp(p["width"], d, rng, reverse=True)
        depth_px, gap_px, mid = int(depth / HSCALE), int(width / HSCALE / 2), template.shape[1] / 2
        if not task.virtual:
            hf[1:depth_px + 1, w:int(mid - gap_px)] = p["wall_height"][0]
            hf[1:depth_px + 1, int(mid + gap_px):-w] = p["wall_height"][0]
        info = (depth, width)
    elif kind == "crawl":
        depth = float(rng.uniform(*p["depth"]))
        h = _lerp(p["height"], d, rng, reverse=True)
        bar = (0.0, depth, h, h + p["wall_height"][0])
        info = (depth, h)
    else:
        raise ValueError(f"unknown obstacle {kind!r}")
    return hf.astype(np.float32), info, offset, bar


@dataclass
class Terrain:
    """The barrier-track grid of one task: absolute heights and the per-track tables (the
    reference's heightfield_raw, track_info_map, block_starting_height_map, track_width_map and
    env_origins) and the crawl bars (rows, cols, blocks, 4: x0, x1, z0, z1 in the world; NaN: none)."""
    task: TrackTask
    rows: int
    cols: int
    heights: np.ndarray          # (X, Y) float32, sample (i, j) at world (i, j) * HSCALE
    track_info: np.ndarray       # (rows + 1, cols, blocks, 3): obstacle id, depth, critical param
    block_start: np.ndarray      # (rows, cols, blocks): each block's start height
    track_width: np.ndarray      # (rows, cols): width inside the edge strips
    origins: np.ndarray          # (rows, cols, 3): track start x, centre y, start height
    bars: np.ndarray             # (rows, cols, blocks, 4)

    @property
    def length(self) -> float:
        return self.task.length

    @property
    def block_length(self) -> float:
        return self.task.block_length

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height at world (x, y) (nearest sample; outside the map: its edge)."""
        i = np.clip(np.rint(np.asarray(x) / HSCALE).astype(int), 0, self.heights.shape[0] - 1)
        j = np.clip(np.rint(np.asarray(y) / HSCALE).astype(int), 0, self.heights.shape[1] - 1)
        return self.heights[i, j]

    def window(self, i0: int, j0: int, n: int) -> np.ndarray:
        """Heights of samples [i0, i0 + n) x [j0, j0 + n) (the map's edge values beyond it)."""
        ii = np.clip(np.arange(i0, i0 + n), 0, self.heights.shape[0] - 1)
        jj = np.clip(np.arange(j0, j0 + n), 0, self.heights.shape[1] - 1)
        return self.heights[np.ix_(ii, jj)]


def build_terrain(task: TrackTask, rng: np.random.Generator, rows: int = NUM_LEVELS,
                  cols: int = NUM_TRACKS) -> Terrain:
    """The task's grid of ``rows`` levels x ``cols`` tracks (barrier_track.py add_terrain_to_sim):
    along each column the tracks of levels 0..rows-1 follow each other, every track a start block and
    ``n_obstacles`` obstacle blocks, with the column's height carried on (the climb's steps add up),
    Perlin noise over each track, lowered edge strips, and a Perlin border around the grid."""
    if rows < 1 or cols < 1:
        raise ValueError(f"a terrain needs >= 1 level and track, got rows={rows}, cols={cols}")
    nb = task.n_blocks
    bx, by = round(task.block_length / HSCALE), round(TRACK_WIDTH / HSCALE)
    tx, border = bx * nb, round(BORDER / HSCALE)
    heights = np.zeros((rows * tx + 2 * border, cols * by + 2 * border), np.float32)
    info = np.zeros((rows + 1, cols, nb, 3))
    start = np.zeros((rows, cols, nb))
    width = np.zeros((rows, cols))
    origins = np.zeros((rows, cols, 3))
    bars = np.full((rows, cols, nb, 4), np.nan)
    for c in range(cols):
        z = 0.0
        for r in range(rows):
            x0, y0 = border + r * tx, border + c * by
            d = level_difficulty(task, r, rows)
            zs = float(rng.uniform(*task.zscale)) if task.zscale[0] != task.zscale[1] else task.zscale[0]
            if task.zscale[0] != task.zscale[1] and zs < task.no_perlin:
                zs = 0.0
            noise = fractal_noise((task.length, TRACK_WIDTH), (tx, by), zs, rng)
            edge = float(rng.uniform(*EDGE_THICKNESS))
            template = np.zeros((bx, by))
            e0 = int(np.ceil(edge / HSCALE))
            template[:, :e0] += EDGE_HEIGHT
            template[:, -e0:] += EDGE_HEIGHT
            origins[r, c] = (x0 * HSCALE, y0 * HSCALE + TRACK_WIDTH / 2, z)
            width[r, c] = TRACK_WIDTH - 2 * edge
            heights[x0:x0 + bx, y0:y0 + by] = template + noise[:bx] + z
            start[r, c, 0] = z
            for k in range(1, nb):
                hf, (depth, crit), offset, bar = obstacle_block(
                    task, template, noise[k * bx:(k + 1) * bx], int(edge / HSCALE) + 1, d, rng)
                heights[x0 + k * bx:x0 + (k + 1) * bx, y0:y0 + by] = hf + z
                info[r, c, k] = (OBSTACLE_IDS[task.obstacle], depth, crit)
                start[r, c, k] = z
                if bar is not None:
                    bx0 = (x0 + k * bx) * HSCALE
                    bars[r, c, k] = (bx0 + bar[0], bx0 + bar[1], z + bar[2], z + bar[3])
                z += offset
        # the border beyond the last level continues at the column's final height
        heights[border + rows * tx:, border + c * by:border + (c + 1) * by] = z
    # Perlin border (border_perlin_noise: the amplitude is the range's low end), one strip per side
    zb = task.zscale[0]
    X, Y = heights.shape
    for sl in ((slice(0, X), slice(0, border)), (slice(0, X), slice(Y - border, Y)),
               (slice(0, border), slice(border, Y - border)),
               (slice(X - border, X), slice(border, Y - border))):
        shape = (sl[0].stop - sl[0].start, sl[1].stop - sl[1].start)
        heights[sl] += fractal_noise((shape[0] * HSCALE, shape[1] * HSCALE), shape, zb,
                                     rng).astype(np.float32)
    return Terrain(task, rows, cols, heights, info, start, width, origins, bars)


# ---------------------------------------------------------------------------------------------
# Queries on the track tables (barrier_track.py), vectorised over points or envs
# ---------------------------------------------------------------------------------------------
def track_index(ter: Terrain, xy: np.ndarray, clipped: bool = True) -> np.ndarray:
    """(…, 2) int: the (level, track) whose cell holds world (x, y) (get_track_idx)."""
    idx = np.floor((xy[..., :2] - BORDER) / np.array([ter.length, TRACK_WIDTH])).astype(np.int64)
    if clipped:
        idx = np.clip(idx, 0, [ter.rows - 1, ter.cols - 1])
    return idx


def _in_block(ter: Terrain, p: np.ndarray):
    """For points (…, 3): their (level, track) clipped, block index, position in the block relative to
    the block's start (x, y from the track's centre, z from the block's start height) and in-grid mask
    (get_penetration_depths)."""
    raw = track_index(ter, p, clipped=False)
    idx = np.clip(raw, 0, [ter.rows - 1, ter.cols - 1])
    inside = (raw[..., 0] >= 0) & (raw[..., 1] >= 0) & (raw[..., 0] < ter.rows) & (raw[..., 1] < ter.cols)
    fwd = p[..., 0] - BORDER - raw[..., 0] * ter.length
    blk = np.floor(fwd / ter.block_length).astype(np.int64)
    blk = np.where((blk >= ter.task.n_blocks) | (blk < 0), 0, blk)
    r, c = idx[..., 0], idx[..., 1]
    rel = np.stack([np.mod(fwd, ter.block_length), p[..., 1] - ter.origins[r, c, 1],
                    p[..., 2] - ter.block_start[r, c, blk]], axis=-1)
    return r, c, blk, rel, inside


def penetration(ter: Terrain, points: np.ndarray, mask_only: bool = False) -> np.ndarray:
    """Penetration depth (or 1 with ``mask_only``) of world points (…, 3) into the obstacle of the
    block they are in, 0 outside any (barrier_track.py get_<kind>_penetration_depths): jump, points
    within its depth below its height (over the block start); crawl, within its depth above the bar's
    bottom; tilt, within its depth farther than half the gap from the centre line; leap, within its
    length lower than LEAP_HEIGHT. A point-in-box test on the track's own table: the crawl bar that
    nothing collides with is penalised this way."""
    r, c, blk, rel, inside = _in_block(ter, points)
    info = ter.track_info[r, c, blk]
    kind, depth, crit = info[..., 0], info[..., 1], info[..., 2]
    within = rel[..., 0] <= depth
    out = np.zeros(points.shape[:-1])
    k = OBSTACLE_IDS
    jump = (kind == k["jump"]) & within & ~((rel[..., 2] > crit) & (rel[..., 2] > 0))
    up = jump & (crit > 0)
    down = jump & (crit < 0)
    crawl = (kind == k["crawl"]) & within & (rel[..., 2] > crit)
    tilt = (kind == k["tilt"]) & within & (np.abs(rel[..., 1]) > crit / 2)
    leap = (kind == k["leap"]) & within & (rel[..., 2] < LEAP_HEIGHT)
    if mask_only:
        out = (up | down | crawl | tilt | leap).astype(np.float64)
    else:
        out = np.where(up, crit - rel[..., 2], out)
        out = np.where(down, -rel[..., 2], out)
        out = np.where(crawl, rel[..., 2] - crit, out)
        out = np.where(tilt, np.abs(rel[..., 1]) - crit / 2, out)
        out = np.where(leap, LEAP_HEIGHT - rel[..., 2], out)
    return np.where(inside, out, 0.0)


def stepping_obstacle(ter: Terrain, points: np.ndarray) -> np.ndarray:
    """(N,) the obstacle id a robot is in: the largest over its points (N, P, 3) of the id of the
    block each point is in, 0 past the obstacle's depth or off the grid (get_stepping_obstacle_info)."""
    raw = track_index(ter, points, clipped=False)
    idx = np.clip(raw, 0, [ter.rows - 1, ter.cols - 1])
    fwd = points[..., 0] - BORDER - raw[..., 0] * ter.length
    blk = np.floor(fwd / ter.block_length).astype(np.int64)
    blk_c = np.clip(blk, 0, ter.task.n_blocks - 1)
    in_track = np.all(raw == idx, axis=-1) & (blk == blk_c)
    info = ter.track_info[idx[..., 0], idx[..., 1], blk_c]
    ids = np.where(in_track & (np.mod(fwd, ter.block_length) <= info[..., 1]), info[..., 0], 0.0)
    return ids.max(axis=-1).astype(np.int64)


def engaging_block(ter: Terrain, base: np.ndarray, min_dx: np.ndarray) -> np.ndarray:
    """(N, 8): the next obstacle's distance along x, its one-hot id (5) and its 2 parameters
    (get_engaging_block_info); ``min_dx`` (N,) is the smallest x offset of the robot's volume points
    from its base."""
    raw = track_index(ter, base, clipped=False)
    idx = np.clip(raw, 0, [ter.rows - 1, ter.cols - 1])
    fwd = base[:, 0] - BORDER - idx[:, 0] * ter.length
    blk = np.floor(fwd / ter.block_length).astype(np.int64)
    blk_c = np.clip(blk, 0, ter.task.n_blocks - 1)
    in_track = np.all(raw == idx, axis=-1) & (blk == blk_c)
    depth = ter.track_info[idx[:, 0], idx[:, 1], blk_c, 1]
    in_blk = np.mod(fwd, ter.block_length)
    nxt = ter.block_length - ENGAGING_NEXT
    engaging = ((in_blk + min_dx) > depth) & (in_blk > 0.0) & (in_blk > nxt)
    next_track = (blk == ter.task.n_blocks - 1) & engaging
    row = idx[:, 0] + next_track
    b = blk_c + engaging
    b = np.where(next_track | ~in_track, 0, b)
    info = ter.track_info[row, idx[:, 1], b]
    dist = row * ter.length + b * ter.block_length + BORDER - base[:, 0]
    onehot = np.zeros((len(base), NUM_OBSTACLE_KINDS + 1))
    onehot[np.arange(len(base)), info[:, 0].astype(np.int64)] = 1.0
    return np.concatenate([dist[:, None], onehot, info[:, 1:]], axis=1)


def sidewall_distance(ter: Terrain, base: np.ndarray) -> np.ndarray:
    """(N, 2): distances of the base to the two inner edges of its track (get_sidewall_distance)."""
    idx = track_index(ter, base)
    w = ter.track_width[idx[:, 0], idx[:, 1]]
    y = base[:, 1] - ter.origins[idx[:, 0], idx[:, 1], 1]
    return np.stack([w / 2 - y, y + w / 2], axis=1)


def passed_obstacle_depths(ter: Terrain, rows: np.ndarray, cols: np.ndarray,
                           distances: np.ndarray) -> np.ndarray:
    """The total obstacle length covered by ``distances`` along each track and the following ones
    (get_passed_obstacle_depths; the reference passes its points' world x, as the batched env does)."""
    rows, dist = rows.astype(np.int64).copy(), np.asarray(distances, np.float64).copy()
    out = np.zeros_like(dist)
    nb, last = ter.task.n_blocks, ter.track_info.shape[0] - 1
    n = len(dist)
    while True:
        infos = ter.track_info[rows, cols]                            # (n, blocks, 3)
        b = np.clip(np.floor(dist / ter.block_length), 0, nb - 1).astype(np.int64)
        passed = np.arange(nb)[None, :] < b[:, None]
        out += np.sum(infos[:, :, 1] * passed, axis=-1)
        between = np.clip(dist - b * ter.block_length, 0, None)
        out += np.minimum(between, infos[np.arange(n), b, 1])
        rows = np.clip(rows + 1, 0, last)
        dist = dist - ter.length
        if np.all(rows >= last) or np.all(dist <= 0):
            return out


# ---------------------------------------------------------------------------------------------
# Reward terms, terminations and the curriculum (legged_robot*.py), vectorised over envs
# ---------------------------------------------------------------------------------------------
REWARD_TERMS = ("tracking_ang_vel", "world_vel_l2norm", "legs_energy_substeps", "alive",
                "penetrate_depth", "penetrate_volume", "exceed_dof_pos_limits", "exceed_torque_limits_i")


def soft_dof_limits(lower: np.ndarray, upper: np.ndarray, soft: float) -> Tuple[np.ndarray, np.ndarray]:
    """The joint range shrunk about its middle to ``soft`` of its width (_process_dof_props)."""
    mid, half = (lower + upper) / 2, (upper - lower) / 2 * soft
    return mid - half, mid + half


def reference_terms(command: np.ndarray, ang_vel_body: np.ndarray, lin_vel_world: np.ndarray,
                 torques: np.ndarray, dof_vel: np.ndarray, dof_pos: np.ndarray,
                 soft_limits: Tuple[np.ndarray, np.ndarray], torque_limit: float,
                 pen_depth: Optional[np.ndarray] = None, pen_volume: Optional[np.ndarray] = None
                 ) -> Dict[str, np.ndarray]:
    """The reference's reward terms before scales, for N envs.

    ``command`` (N, 3) vx, vy, yaw rate; ``ang_vel_body`` (N, 3); ``lin_vel_world`` (N, 3);
    ``torques`` (N, S, 12) the torque of each of the S physics steps; ``dof_vel`` / ``dof_pos``
    (N, S, 12) after each; ``pen_depth`` / ``pen_volume`` (N, P) the points' penetration depth / mask
    already times (point speed + 1e-3). Terms: tracking_ang_vel exp(-(cmd_yaw - w_z)^2 / 0.25);
    world_vel_l2norm |cmd_xy - v_xy (world)|; legs_energy_substeps mean_s sum_j (tau qdot)^2; alive 1;
    penetrate_* sums over the points; exceed_dof_pos_limits mean_s of the number of joints outside the
    soft limits; exceed_torque_limits_i 1 if any |tau| > torque_limit in any physics step."""
    n = len(command)
    lo, hi = soft_limits
    out = {
        "tracking_ang_vel": np.exp(-np.square(command[:, 2] - ang_vel_body[:, 2]) / SIGMA),
        "world_vel_l2norm": np.linalg.norm(command[:, :2] - lin_vel_world[:, :2], axis=1),
        "legs_energy_substeps": np.mean(np.sum(np.square(torques * dof_vel), axis=-1), axis=-1),
        "alive": np.ones(n),
        "exceed_dof_pos_limits": np.mean(np.sum((dof_pos < lo) | (dof_pos > hi), axis=-1), axis=-1),
        "exceed_torque_limits_i": np.any(np.abs(torques) > torque_limit, axis=(1, 2)).astype(np.float64),
        "penetrate_depth": np.zeros(n) if pen_depth is None else pen_depth.sum(axis=-1),
        "penetrate_volume": np.zeros(n) if pen_volume is None else pen_volume.sum(axis=-1),
    }
    return out


def total_reward(task: TrackTask, terms: Mapping[str, np.ndarray], dt: float,
                 only_positive: bool = True) -> Tuple[np.ndarray, Dict[str, np.ndarray]]:
    """sum of term x scale x dt over the task's terms, clipped at 0 (96317ac's only_positive_rewards);
    returns the total and the scaled terms."""
    scaled = {k: terms[k] * task.scales[k] * dt for k in task.scales}
    total = np.sum(list(scaled.values()), axis=0)
    return (np.maximum(total, 0.0) if only_positive else total), scaled


def euler_xyz(quat_wxyz: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw in (-pi, pi] of (N, 4) quaternions (w, x, y, z) (get_euler_xyz)."""
    w, x, y, z = (quat_wxyz[:, i] for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def terminations(task: TrackTask, ter: Terrain, rpy: np.ndarray, base: np.ndarray,
                 origin_z: np.ndarray, stepping: np.ndarray, base_contact: np.ndarray
                 ) -> Dict[str, np.ndarray]:
    """(N,) bool per reason (check_termination): base contact; |roll| / |pitch| / low base over the
    thresholds of the obstacle the robot is in (check_obstacle_conditioned_threshold: an obstacle without
    its own threshold is not checked); a high base; off the track (out_of_track: the two edge distances
    differ by > 1 m, or one is <= 0)."""
    z = base[:, 2] - origin_z

    def by_obstacle(values, thresholds, low):
        out = np.zeros(len(values), bool)
        for oid, thr in thresholds.items():
            sel = stepping == oid
            out |= sel & ((values < thr) if low else (values > thr))
        return out

    out = {"contact": base_contact,
           "roll": by_obstacle(np.abs(rpy[:, 0]), task.roll, False),
           "pitch": by_obstacle(np.abs(rpy[:, 1]), task.pitch, False),
           "z_low": by_obstacle(z, task.z_low, True),
           "z_high": z > task.z_high}
    if task.out_of_track:
        side = sidewall_distance(ter, base)
        out["out_of_track"] = (np.abs(side[:, 0] - side[:, 1]) > 1.0) | (side[:, 0] <= 0) | (side[:, 1] <= 0)
    return out


def curriculum_moves(task: TrackTask, ter: Terrain, base_xy: np.ndarray, origins_xy: np.ndarray,
                     command: np.ndarray, levels: np.ndarray, cols: np.ndarray,
                     furthest_x: np.ndarray, pen_sums: Mapping[str, np.ndarray], dt: float
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """(move_up, move_down) for envs that end an episode (_get_terrain_curriculum_move). Solid
    tracks: up if the robot got farther than half the track from its origin, down if it got less than
    |command| x 10 s. Virtual tracks (crawl): up if it got past 1.5 blocks and the episode's penetration
    per metre of obstacle passed (``pen_sums``: the episodes' scaled penetrate_* sums) is under the
    harder thresholds, down if it did not get that far or is over the easier ones."""
    dist = np.linalg.norm(base_xy - origins_xy, axis=1)
    if not task.virtual:
        up = dist > ter.length / 2
        down = (dist < np.linalg.norm(command[:, :2], axis=1) * EPISODE_SECONDS * 0.5) & ~up
        return up, down
    moved = dist > ter.block_length * 1.5
    passed = passed_obstacle_depths(ter, levels, cols, furthest_x) + 1e-12
    vh, ve, dh, de = task.pen_thresholds
    pv = pen_sums["penetrate_volume"] / passed / (task.scales["penetrate_volume"] * dt)
    pd = pen_sums["penetrate_depth"] / passed / (task.scales["penetrate_depth"] * dt)
    up = (pv < vh) & (pd < dh) & moved
    down = ~moved | (pv > ve) | (pd > de)
    return up, down


def next_levels(levels: np.ndarray, up: np.ndarray, down: np.ndarray, rng: np.random.Generator,
                num_levels: int = NUM_LEVELS) -> np.ndarray:
    """levels + up - down, at least 0; past the top level a random level (_update_terrain_curriculum)."""
    new = levels + up.astype(np.int64) - down.astype(np.int64)
    top = new >= num_levels
    new = np.where(top, rng.integers(0, num_levels, len(new)), np.maximum(new, 0))
    return new


# ---------------------------------------------------------------------------------------------
# Volume points: where a robot's body is, for the penetration terms (a1_field_config.py
# sim.body_measure_points), in each body's frame
# ---------------------------------------------------------------------------------------------
def _grid(x, y, z, transform) -> np.ndarray:
    g = np.stack(np.meshgrid(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float),
                             indexing="ij"), axis=-1).reshape(-1, 3)
    t, (r, p, yw) = np.asarray(transform[:3], float), transform[3:]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(yw), np.sin(yw)
    rot = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                    [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                    [-sp, cp * sr, cp * cr]])
    return g @ rot.T + t


_THIGH_X = [-0.16, -0.158, -0.156, -0.154, -0.152, -0.15, -0.145, -0.14, -0.135, -0.13, -0.125, -0.12,
            -0.115, -0.11, -0.105, -0.1, -0.095, -0.09, -0.085, -0.08, -0.075, -0.07, -0.065, -0.05,
            0.0, 0.05, 0.1]


def volume_points(kind: str = "reference") -> Dict[str, Tuple[np.ndarray, float]]:
    """Points (P, 3) in the frames of the trunk ("base"), each thigh and each calf, and the weight of
    each point. ``"reference"``: the reference's grids (425 + 4 x 540 + 4 x 81 = 2909 points a robot),
    weight 1. ``"coarse"``: every other value along each axis of the same boxes, weighted so that each
    body's points sum to the reference's count (the penetration sums keep their scale; 497
    points, 5.9x fewer)."""
    pi2 = np.pi / 2
    ref = {"base": (np.arange(-0.2, 0.31, 0.03), [-0.08, -0.04, 0.0, 0.04, 0.08],
                    np.arange(-0.061, 0.061, 0.03), [0.0, 0.0, 0.005, 0.0, 0.0, 0.0]),
           "thigh": (_THIGH_X, [-0.015, -0.01, 0.0, -0.01, 0.015], [-0.03, -0.015, 0.0, 0.015],
                     [0.0, 0.0, -0.1, 0.0, pi2, 0.0]),
           "calf": (np.arange(-0.13, 0.111, 0.03), [-0.015, 0.0, 0.015], [-0.015, 0.0, 0.015],
                    [0.0, 0.0, -0.11, 0.0, pi2, 0.0])}
    if kind not in ("reference", "coarse"):
        raise ValueError(f"volume points must be 'reference' or 'coarse', got {kind!r}")
    out = {}
    for body, (x, y, z, tf) in ref.items():
        full = _grid(x, y, z, tf)
        if kind == "reference":
            out[body] = (full, 1.0)
        else:
            pts = _grid(np.asarray(x)[::2], np.asarray(y)[::2], np.asarray(z)[::2], tf)
            out[body] = (pts, len(full) / len(pts))
    return out


# ---------------------------------------------------------------------------------------------
# The shaped reward on arrays (the gymnasium env's reward, an option of the batched env)
# ---------------------------------------------------------------------------------------------
def shaped_reward(task: str, vx: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                  tau: np.ndarray) -> np.ndarray:
    """:func:`reward` for N envs at once: vx, y, yaw (N,), tau (N, 12)."""
    if task not in TARGET_SPEED:
        raise ValueError(f"unknown A1 task {task!r}; valid tasks: {list(TASKS)}")
    v = TARGET_SPEED[task]
    effort = 1.0 - 0.2 * np.mean(np.clip(np.asarray(tau) / TAU_MAX, -1.0, 1.0) ** 2, axis=-1)
    return (np.exp(-((vx - v) / (0.5 * v)) ** 2) * (1.0 + np.cos(yaw)) / 2.0 * np.exp(-(y / 1.0) ** 2)
            * effort)
