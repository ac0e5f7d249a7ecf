"""Task rewards and initial states, as defined by dm_control's suite and URLB.

tol = ``dm_control.utils.rewards.tolerance``. Sources (formulas and constants, not code):

* walker stand / walk / run: dm_control ``suite/walker.py`` (PlanarWalker): stand height 1.2, walk speed 1,
  run speed 8;
* walker flip: URLB ``custom_dmc_tasks/walker.py``: spin speed 5, angular momentum of the torso subtree
  about the world y axis;
* quadruped walk / run: dm_control ``suite/quadruped.py`` (Move): speeds 0.5 / 5;
* quadruped stand / jump: URLB ``custom_dmc_tasks/quadruped.py``: stand = upright, jump height 1.0.

Initial states: walker, every task: the limited joints are drawn uniformly in their range and the
rotational ones uniformly in angle (``randomize_limited_and_rotational_joints``). Quadruped, every task: a
uniformly random orientation, lowered to the lowest height without contacts (suite's
``_find_non_contacting_height``).

Each function takes a dm_control ``Physics`` of the matching domain (``envs.dmc``), whose helper
methods read the state (torso height, upright, ...).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Tuple

import numpy as np

from envs.rendering import ensure_backend

ensure_backend()   # before anything imports dm_control's rendering (MUJOCO_GL is read at import)

from dm_control.utils.rewards import tolerance  # noqa: E402

INF = float("inf")

# walker (dm_control suite / URLB)
WALKER_STAND_HEIGHT = 1.2
WALKER_WALK_SPEED = 1.0
WALKER_RUN_SPEED = 8.0
WALKER_SPIN_SPEED = 5.0
# quadruped (dm_control suite / URLB)
QUADRUPED_WALK_SPEED = 0.5
QUADRUPED_RUN_SPEED = 5.0
QUADRUPED_JUMP_HEIGHT = 1.0


# ---------------------------------------------------------------------------------------------
# Physical quantities
# ---------------------------------------------------------------------------------------------
def walker_torso_height(physics) -> float:
    return float(physics.named.data.xpos["torso", "z"])


def walker_torso_upright(physics) -> float:
    return float(physics.named.data.xmat["torso", "zz"])


def walker_com_velocity(physics) -> float:
    """x-velocity of the centre of mass (the suite's ``torso_subtreelinvel`` sensor)."""
    return float(physics.named.data.sensordata["torso_subtreelinvel"][0])


def walker_angular_momentum(physics) -> float:
    """Angular momentum of the torso subtree about the world y axis (URLB's ``angmomentum``)."""
    return float(physics.named.data.subtree_angmom["torso"][1])


def quadruped_torso_upright(physics) -> float:
    """z component of the torso's z axis."""
    return float(physics.named.data.xmat["torso", "zz"])


def quadruped_torso_velocity_x(physics) -> float:
    """Forward velocity of the torso in its own frame (the ``velocimeter`` sensor)."""
    return float(physics.named.data.sensordata["velocimeter"][0])


def quadruped_com_height(physics) -> float:
    """Height of the centre of mass: URLB's ``center_of_mass`` sensor (subtreecom of the torso)."""
    return float(physics.named.data.sensordata["center_of_mass"][2])


# ---------------------------------------------------------------------------------------------
# Rewards
# ---------------------------------------------------------------------------------------------
def walker_stand_reward(physics) -> float:
    standing = tolerance(walker_torso_height(physics), bounds=(WALKER_STAND_HEIGHT, INF),
                         margin=WALKER_STAND_HEIGHT / 2)
    upright = (1.0 + walker_torso_upright(physics)) / 2.0
    return float((3.0 * standing + upright) / 4.0)


def _walker_move_reward(physics, speed: float) -> float:
    move = tolerance(walker_com_velocity(physics), bounds=(speed, INF), margin=speed / 2,
                     value_at_margin=0.5, sigmoid="linear")
    return float(walker_stand_reward(physics) * (5.0 * move + 1.0) / 6.0)


def walker_walk_reward(physics) -> float:
    return _walker_move_reward(physics, WALKER_WALK_SPEED)


def walker_run_reward(physics) -> float:
    return _walker_move_reward(physics, WALKER_RUN_SPEED)


def walker_flip_reward(physics) -> float:
    spin = tolerance(walker_angular_momentum(physics), bounds=(WALKER_SPIN_SPEED, INF),
                     margin=WALKER_SPIN_SPEED, value_at_margin=0, sigmoid="linear")
    return float(walker_stand_reward(physics) * (5.0 * spin + 1.0) / 6.0)


def quadruped_upright_reward(physics) -> float:
    # deviation angle 0: bounds (cos 0, inf) = (1, inf), margin 1 + cos 0 = 2
    return float(tolerance(quadruped_torso_upright(physics), bounds=(1.0, INF), margin=2.0,
                           value_at_margin=0, sigmoid="linear"))


def quadruped_stand_reward(physics) -> float:
    return quadruped_upright_reward(physics)


def quadruped_jump_reward(physics) -> float:
    jump = tolerance(quadruped_com_height(physics), bounds=(QUADRUPED_JUMP_HEIGHT, INF),
                     margin=QUADRUPED_JUMP_HEIGHT, value_at_margin=0.5, sigmoid="linear")
    return float(quadruped_upright_reward(physics) * jump)


def _quadruped_move_reward(physics, speed: float) -> float:
    move = tolerance(quadruped_torso_velocity_x(physics), bounds=(speed, INF), margin=speed,
                     value_at_margin=0.5, sigmoid="linear")
    return float(quadruped_upright_reward(physics) * move)


def quadruped_walk_reward(physics) -> float:
    return _quadruped_move_reward(physics, QUADRUPED_WALK_SPEED)


def quadruped_run_reward(physics) -> float:
    return _quadruped_move_reward(physics, QUADRUPED_RUN_SPEED)


# ---------------------------------------------------------------------------------------------
# Initial states (called inside ``physics.reset_context()``)
# ---------------------------------------------------------------------------------------------
def walker_initialize(physics, random: np.random.RandomState) -> None:
    from dm_control.suite.utils import randomizers
    randomizers.randomize_limited_and_rotational_joints(physics, random)


def quadruped_initialize(physics, random: np.random.RandomState) -> None:
    from dm_control.suite import quadruped
    orientation = random.randn(4)
    orientation /= np.linalg.norm(orientation)
    quadruped._find_non_contacting_height(physics, orientation)  # noqa: SLF001 (suite helper)


@dataclass(frozen=True)
class TaskDef:
    domain: str
    name: str
    reward: Callable[[object], float]
    initialize: Callable[[object, np.random.RandomState], None]
    source: str                 # "dm_control" | "URLB"
    speed: float = 0.0          # target speed (sets the quadruped floor size, as the suite does)


TASKS: Dict[Tuple[str, str], TaskDef] = {
    ("walker", "stand"): TaskDef("walker", "stand", walker_stand_reward, walker_initialize,
                                 "dm_control"),
    ("walker", "walk"): TaskDef("walker", "walk", walker_walk_reward, walker_initialize,
                                "dm_control", WALKER_WALK_SPEED),
    ("walker", "run"): TaskDef("walker", "run", walker_run_reward, walker_initialize,
                               "dm_control", WALKER_RUN_SPEED),
    ("walker", "flip"): TaskDef("walker", "flip", walker_flip_reward, walker_initialize, "URLB"),
    ("quadruped", "stand"): TaskDef("quadruped", "stand", quadruped_stand_reward,
                                    quadruped_initialize, "URLB", QUADRUPED_WALK_SPEED),
    ("quadruped", "jump"): TaskDef("quadruped", "jump", quadruped_jump_reward,
                                   quadruped_initialize, "URLB", QUADRUPED_WALK_SPEED),
    ("quadruped", "walk"): TaskDef("quadruped", "walk", quadruped_walk_reward,
                                   quadruped_initialize, "dm_control", QUADRUPED_WALK_SPEED),
    ("quadruped", "run"): TaskDef("quadruped", "run", quadruped_run_reward,
                                  quadruped_initialize, "dm_control", QUADRUPED_RUN_SPEED),
}


def get_task(domain: str, task: str) -> TaskDef:
    try:
        return TASKS[(domain, task)]
    except KeyError:
        valid = sorted(t for d, t in TASKS if d == domain)
        raise ValueError(f"unknown task {task!r} for domain {domain!r}; valid tasks: {valid}") \
            from None
