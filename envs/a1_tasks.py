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
