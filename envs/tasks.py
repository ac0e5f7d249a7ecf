"""Task rewards and initial states, as defined by dm_control's suite and URLB.

tol = ``dm_control.utils.rewards.tolerance``. Sources (formulas and constants, not code):

* walker stand / walk / run: dm_control ``suite/walker.py`` (PlanarWalker): stand height 1.2, walk speed 1,
  run speed 8;
* walker flip: URLB ``custom_dmc_tasks/walker.py``: spin speed 5, angular momentum of the torso subtree
  about the world y axis;
* quadruped walk / run: dm_control ``suite/quadruped.py`` (Move): speeds 0.5 / 5;
* quadruped stand / jump: URLB ``custom_dmc_tasks/quadruped.py``: stand = upright, jump height 1.0;
* cheetah run: dm_control ``suite/cheetah.py``: tol(v_x, (10, inf), margin 10, linear, value 0 at margin),
  v_x = x-velocity of the centre of mass (``torso_subtreelinvel``);
* cheetah run_backward / flip / flip_backward: URLB ``custom_dmc_tasks/cheetah.py``: the same tolerance
  on -v_x (run_backward), and on +L_y / -L_y with spin speed 5 (flip / flip_backward), L_y = angular
  momentum of the torso subtree about the world y axis;
* humanoid stand / walk / run: dm_control ``suite/humanoid.py``: stand = tol(head height, (1.4, inf),
  margin 0.35) x tol(upright, (0.9, inf), margin 1.9, linear); small control = (4 + mean_i
  tol(u_i, margin 1, quadratic)) / 5, over the humanoid's own 21 controls; stand: x mean tol(v_xy,
  margin 2); walk / run: x (5 tol(|v_xy|, (s, inf), margin s, linear) + 1) / 6, s = 1 / 10.

Initial states: walker, every task: the limited joints are drawn uniformly in their range and the
rotational ones uniformly in angle (``randomize_limited_and_rotational_joints``). Quadruped, every task: a
uniformly random orientation, lowered to the lowest height without contacts (suite's
``_find_non_contacting_height``). Cheetah, every task: limited joints uniform in their range, then 200
physics steps to settle, time reset to 0 (dm_control and URLB alike). Humanoid, every task: limited and
rotational joints drawn as for the walker, redrawn until nothing is in contact.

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
# cheetah (dm_control suite / URLB)
CHEETAH_RUN_SPEED = 10.0
CHEETAH_SPIN_SPEED = 5.0
# humanoid (dm_control suite)
HUMANOID_STAND_HEIGHT = 1.4
HUMANOID_WALK_SPEED = 1.0
HUMANOID_RUN_SPEED = 10.0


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


def cheetah_com_velocity(physics) -> float:
    """x-velocity of the centre of mass (the ``torso_subtreelinvel`` sensor, dm_control's ``speed``)."""
    return float(physics.named.data.sensordata["torso_subtreelinvel"][0])


def cheetah_angular_momentum(physics) -> float:
    """Angular momentum of the torso subtree about the world y axis (URLB's ``angmomentum``)."""
    return float(physics.named.data.subtree_angmom["torso"][1])


def humanoid_head_height(physics) -> float:
    return float(physics.named.data.xpos["head", "z"])


def humanoid_torso_upright(physics) -> float:
    return float(physics.named.data.xmat["torso", "zz"])


def humanoid_com_velocity_xy(physics) -> np.ndarray:
    """Horizontal velocity of the centre of mass (``torso_subtreelinvel`` sensor), shape (2,)."""
    return np.array(physics.named.data.sensordata["torso_subtreelinvel"][:2], np.float64)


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


def _cheetah_tol(value: float, target: float) -> float:
    return float(tolerance(value, bounds=(target, INF), margin=target, value_at_margin=0,
                           sigmoid="linear"))


def cheetah_run_reward(physics) -> float:
    return _cheetah_tol(cheetah_com_velocity(physics), CHEETAH_RUN_SPEED)


def cheetah_run_backward_reward(physics) -> float:
    return _cheetah_tol(-cheetah_com_velocity(physics), CHEETAH_RUN_SPEED)


def cheetah_flip_reward(physics) -> float:
    return _cheetah_tol(cheetah_angular_momentum(physics), CHEETAH_SPIN_SPEED)


def cheetah_flip_backward_reward(physics) -> float:
    return _cheetah_tol(-cheetah_angular_momentum(physics), CHEETAH_SPIN_SPEED)


def _humanoid_reward(physics, speed: float) -> float:
    standing = tolerance(humanoid_head_height(physics), bounds=(HUMANOID_STAND_HEIGHT, INF),
                         margin=HUMANOID_STAND_HEIGHT / 4)
    upright = tolerance(humanoid_torso_upright(physics), bounds=(0.9, INF), sigmoid="linear",
                        margin=1.9, value_at_margin=0)
    small_control = tolerance(np.asarray(physics.data.ctrl), margin=1, value_at_margin=0,
                              sigmoid="quadratic").mean()
    small_control = (4.0 + small_control) / 5.0
    v_xy = humanoid_com_velocity_xy(physics)
    if speed == 0:
        motion = tolerance(v_xy, margin=2).mean()
    else:
        move = tolerance(np.linalg.norm(v_xy), bounds=(speed, INF), margin=speed,
                         value_at_margin=0, sigmoid="linear")
        motion = (5.0 * move + 1.0) / 6.0
    return float(small_control * standing * upright * motion)


def humanoid_stand_reward(physics) -> float:
    return _humanoid_reward(physics, 0.0)


def humanoid_walk_reward(physics) -> float:
    return _humanoid_reward(physics, HUMANOID_WALK_SPEED)


def humanoid_run_reward(physics) -> float:
    return _humanoid_reward(physics, HUMANOID_RUN_SPEED)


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


def cheetah_initialize(physics, random: np.random.RandomState) -> None:
    limited = physics.model.jnt_limited == 1          # every cheetah joint has one DoF
    lower, upper = physics.model.jnt_range[limited].T
    physics.data.qpos[limited] = random.uniform(lower, upper)
    physics.step(nstep=200)                          # settle, as dm_control and URLB do
    physics.data.time = 0


def humanoid_initialize(physics, random: np.random.RandomState) -> None:
    from dm_control.suite.utils import randomizers
    while True:                                      # a configuration without contacts
        randomizers.randomize_limited_and_rotational_joints(physics, random)
        physics.after_reset()
        if physics.data.ncon == 0:
            return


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
    ("cheetah", "run"): TaskDef("cheetah", "run", cheetah_run_reward, cheetah_initialize,
                                "dm_control", CHEETAH_RUN_SPEED),
    ("cheetah", "run_backward"): TaskDef("cheetah", "run_backward", cheetah_run_backward_reward,
                                         cheetah_initialize, "URLB", CHEETAH_RUN_SPEED),
    ("cheetah", "flip"): TaskDef("cheetah", "flip", cheetah_flip_reward, cheetah_initialize,
                                 "URLB"),
    ("cheetah", "flip_backward"): TaskDef("cheetah", "flip_backward", cheetah_flip_backward_reward,
                                          cheetah_initialize, "URLB"),
    ("humanoid", "stand"): TaskDef("humanoid", "stand", humanoid_stand_reward, humanoid_initialize,
                                   "dm_control"),
    ("humanoid", "walk"): TaskDef("humanoid", "walk", humanoid_walk_reward, humanoid_initialize,
                                  "dm_control", HUMANOID_WALK_SPEED),
    ("humanoid", "run"): TaskDef("humanoid", "run", humanoid_run_reward, humanoid_initialize,
                                 "dm_control", HUMANOID_RUN_SPEED),
}


def get_task(domain: str, task: str) -> TaskDef:
    try:
        return TASKS[(domain, task)]
    except KeyError:
        valid = sorted(t for d, t in TASKS if d == domain)
        raise ValueError(f"unknown task {task!r} for domain {domain!r}; valid tasks: {valid}") \
            from None
