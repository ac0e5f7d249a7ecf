"""DMC embodiment envs (walker / quadruped / cheetah / humanoid, scaled or re-shaped) as gymnasium envs.

One env = one embodiment of one suite, one task. The paper's DMC-pixels setting: 64x64 RGB uint8
frames, channels first, camera 0 (walker, cheetah, humanoid) / 2 (quadruped), action repeat 2, 1000
control steps per episode (500 agent steps), actions in [-1, 1].

Actions: the agent's unified action (suite.action_dim) is clipped to [-1, 1], sliced to the robot's own
actuators (``ActionProjector``: the first ``nu`` dims; the rest are ignored, so they cost nothing and earn
nothing), then mapped linearly onto each actuator's ``ctrlrange`` [lo, hi]: ctrl = lo + (a + 1)(hi - lo)/2,
as dm_control's ``action_scale.Wrapper(minimum=-1, maximum=1)`` does in URLB and the official code
(CEURL ``DMC_image/envs.py:540``). This is the identity where the range is [-1, 1] (walker, cheetah,
humanoid) but not for the quadruped ([-1, 1], [-1, 1.1], [-0.8, 0.8]).

Cost model: a 64x64 frame costs ~20 ms (walker) / ~40 ms (quadruped) on a CPU, a control step well
under 1 ms. So the env renders exactly once per agent step (after the last repeat), reuses one camera
(scene + pixel buffer) for the whole life of the env, and does no per-step work beyond physics, the
optional task reward and one frame copy (into a fresh array, or into a caller-owned buffer such as the
vector env's shared memory, see ``image_out``). The state vector is only computed with ``obs_state``; in
a mixed suite it is zero-padded to the largest robot's state size, so every embodiment has one shape.

Embodiment parameters are applied by name through ``PARAM_APPLIERS`` (model arrays, scaled once after
compilation; the model is never reset, so they persist across resets; inertia is not scaled, as in the
official code) or ``XML_EDITORS`` (MJCF edits before compilation, ``envs/morph.py``). The edited MJCF
text is cached per (robot, task, MJCF parameters), so an edit runs once per embodiment in a process,
never per env build or reset.
"""
from __future__ import annotations

from dataclasses import dataclass
import functools
from typing import Callable, Dict, Optional, Tuple

import gymnasium as gym
import numpy as np

from envs.base import EmbodimentEnv
from envs.registry import EmbodimentSpec, SuiteSpec, get_suite
from envs.rendering import chosen_backend, ensure_backend

ensure_backend()   # MUJOCO_GL must be final before dm_control is imported

from dm_control.mujoco.engine import Camera  # noqa: E402
from dm_control.suite import cheetah, common, humanoid, quadruped, walker  # noqa: E402

from envs import tasks as _tasks  # noqa: E402
from envs.morph import XML_EDITORS  # noqa: E402,F401  (name -> MJCF editor, see envs/morph.py)


# ---------------------------------------------------------------------------------------------
# Embodiment parameters
# ---------------------------------------------------------------------------------------------
def _scale_body_mass(physics, value: float) -> None:
    physics.model.body_mass[:] = physics.model.body_mass * value     # every body; not inertia


def _scale_dof_damping(physics, value: float) -> None:
    physics.model.dof_damping[:] = physics.model.dof_damping * value  # every DoF


# name -> fn(physics, value): edits of the compiled model's arrays (once, at construction)
PARAM_APPLIERS: Dict[str, Callable[[object, float], None]] = {
    "mass": _scale_body_mass,
    "damping": _scale_dof_damping,
}
# XML_EDITORS (imported above): name -> fn(xml, value) -> xml, MJCF edits before compilation.


# ---------------------------------------------------------------------------------------------
# Domains
# ---------------------------------------------------------------------------------------------
def _walker_xml(task: _tasks.TaskDef):
    return common.read_model("walker.xml"), common.ASSETS


def _quadruped_xml(task: _tasks.TaskDef):
    # As the suite (and URLB): floor size = time limit (20 s) x the task's speed.
    return quadruped.make_model(floor_size=20 * task.speed), common.ASSETS


def _cheetah_xml(task: _tasks.TaskDef):
    return common.read_model("cheetah.xml"), common.ASSETS


def _humanoid_xml(task: _tasks.TaskDef):
    return common.read_model("humanoid.xml"), common.ASSETS


def _walker_state(physics) -> np.ndarray:
    # the suite's PlanarWalker observation: orientations (14), height (1), velocity (9)
    return np.concatenate([physics.orientations(), [physics.torso_height()],
                           physics.velocity()]).astype(np.float32)


def _quadruped_state(physics) -> np.ndarray:
    # the suite's Move observation: egocentric state, torso velocity, upright, imu, force/torque
    parts = [np.asarray(v, np.float64).ravel()
             for v in quadruped._common_observations(physics).values()]  # noqa: SLF001
    return np.concatenate(parts).astype(np.float32)


def _cheetah_state(physics) -> np.ndarray:
    # the suite's observation: positions without the horizontal one (8), velocities (9)
    return np.concatenate([physics.data.qpos[1:], physics.velocity()]).astype(np.float32)


def _humanoid_state(physics) -> np.ndarray:
    # the suite's (non-pure) observation: joint angles (21), head height (1), extremities (12), torso
    # vertical (3), com velocity (3), velocity (27)
    return np.concatenate([physics.joint_angles(), [physics.head_height()], physics.extremities(),
                           physics.torso_vertical_orientation(),
                           physics.center_of_mass_velocity(), physics.velocity()]).astype(np.float32)


@dataclass(frozen=True)
class DomainDef:
    physics_cls: type
    xml: Callable
    control_timestep: float
    state: Callable[[object], np.ndarray]
    state_dim: int = 0              # len(state(physics)), to pad mixed suites without building models
    camera: int = 0                 # default camera where the suite sets none (mixed suites)


DOMAINS: Dict[str, DomainDef] = {
    "walker": DomainDef(walker.Physics, _walker_xml, 0.025, _walker_state, 24, 0),
    "quadruped": DomainDef(quadruped.Physics, _quadruped_xml, 0.02, _quadruped_state, 78, 2),
    # dm_control's cheetah has no control_timestep of its own: the model's 0.01 (1000 steps in 10 s)
    "cheetah": DomainDef(cheetah.Physics, _cheetah_xml, 0.01, _cheetah_state, 17, 0),
    "humanoid": DomainDef(humanoid.Physics, _humanoid_xml, 0.025, _humanoid_state, 67, 0),
}


@functools.lru_cache(maxsize=64)
def _model_xml(robot: str, task: str, xml_params: Tuple[Tuple[str, float], ...]) -> str:
    """The robot's MJCF for ``task`` with the MJCF edits applied (cached: once per embodiment)."""
    xml, _ = DOMAINS[robot].xml(_tasks.get_task(robot, task))
    for k, v in xml_params:
        xml = XML_EDITORS[k](xml, v)
    return xml.decode() if isinstance(xml, bytes) else xml


def ctrl_affine(ctrlrange: np.ndarray, limited: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(offset, scale) with ctrl = offset + scale * a mapping a in [-1, 1] onto [lo, hi] per actuator.

    Unlimited actuators keep the action as is (offset 0, scale 1)."""
    lo, hi = ctrlrange[:, 0].astype(np.float64), ctrlrange[:, 1].astype(np.float64)
    scale = np.where(limited, (hi - lo) / 2.0, 1.0)
    offset = np.where(limited, (hi + lo) / 2.0, 0.0)
    return offset, scale


def validate_args(suite: SuiteSpec, task: str, embodiment_id, image_size, action_repeat,
                  episode_frames, camera, shadowsize) -> Tuple[EmbodimentSpec, int]:
    """Checks all that can be checked without building a model. Returns (embodiment, camera)."""
    suite.check_task(task)
    emb = suite.embodiment(embodiment_id)
    if isinstance(image_size, bool) or not isinstance(image_size, (int, np.integer)) \
            or image_size < 1:
        raise ValueError(f"image_size must be a positive int (e.g. 64), got {image_size!r}")
    if isinstance(action_repeat, bool) or not isinstance(action_repeat, (int, np.integer)) \
            or action_repeat < 1:
        raise ValueError(f"action_repeat must be an int >= 1, got {action_repeat!r}")
    if isinstance(episode_frames, bool) or not isinstance(episode_frames, (int, np.integer)) \
            or episode_frames < action_repeat or episode_frames % action_repeat:
        raise ValueError(f"episode_frames must be a positive multiple of action_repeat="
                         f"{action_repeat}, got {episode_frames!r}")
    if camera is None:
        camera = suite.camera
    if camera is None:                       # mixed suites: each robot's own camera
        robot = suite.robot_of(emb.id)
        if robot not in DOMAINS:
            raise ValueError(f"embodiment {emb.name!r} is a {robot!r}; DMC robots: {list(DOMAINS)}")
        camera = DOMAINS[robot].camera
    if isinstance(camera, bool) or not isinstance(camera, (int, np.integer)) or camera < -1:
        raise ValueError(f"camera must be an int camera index (-1 = free camera), got {camera!r}")
    if isinstance(shadowsize, bool) or not isinstance(shadowsize, (int, np.integer)) \
            or shadowsize < 0:
        raise ValueError(f"shadowsize must be an int >= 0 (0 = the model's own), got "
                         f"{shadowsize!r}")
    unknown = [k for k in emb.params if k not in PARAM_APPLIERS and k not in XML_EDITORS]
    if unknown:
        raise ValueError(f"embodiment {emb.name!r} has parameters {unknown} that no applier knows; "
                         f"known: {sorted(PARAM_APPLIERS) + sorted(XML_EDITORS)}")
    return emb, int(camera)


class DMCEnv(EmbodimentEnv):
    """A DMC embodiment as a gymnasium env (see module doc; the common frame: envs/base.py). Built by
    :func:`envs.make_env`."""

    def __init__(self, suite: str, task: str, embodiment_id: int, seed: Optional[int] = 0,
                 image_size: int = 64, action_repeat: int = 2, episode_frames: int = 1000,
                 reward_free: bool = False, obs_state: bool = False, shadowsize: int = 0,
                 camera: Optional[int] = None, obs_scale: bool = False, pixels: bool = True,
                 render_mode: Optional[str] = "rgb_array"):
        spec = suite if isinstance(suite, SuiteSpec) else get_suite(suite)
        if spec.kind != "dmc" or any(r not in DOMAINS for r in spec.robots):
            raise ValueError(f"suite {spec.name!r} is not a DMC suite; DMC domains: "
                             f"{list(DOMAINS)}")
        emb, camera = validate_args(spec, task, embodiment_id, image_size, action_repeat,
                                    episode_frames, camera, shadowsize)
        robot = spec.robot_of(emb.id)
        robot_task = spec.task_for(emb.id, task)     # a mixed suite's pair: this robot's part
        self._setup(spec, emb, task, reward_free, render_mode, chosen_backend(), action_repeat,
                    episode_frames)
        domain = DOMAINS[robot]
        taskdef = _tasks.get_task(robot, robot_task)
        self.robot, self.robot_task = robot, robot_task

        # --- model: MJCF edits (cached), compile, array edits (once; reset never touches the model) ---
        xml_params = tuple((k, float(v)) for k, v in emb.params.items() if k in XML_EDITORS)
        xml = _model_xml(robot, robot_task, xml_params)
        physics = domain.physics_cls.from_xml_string(xml, common.ASSETS)
        for k, v in emb.params.items():
            if k in PARAM_APPLIERS:
                PARAM_APPLIERS[k](physics, v)
        if shadowsize:
            physics.model.vis.quality.shadowsize = int(shadowsize)   # before the GL context exists
        ncam = physics.model.ncam
        if camera >= ncam:
            raise ValueError(f"camera {camera} does not exist in the {spec.domain} model; valid "
                             f"cameras: -1 (free), 0..{ncam - 1}")
        maxsize = min(physics.model.vis.global_.offwidth, physics.model.vis.global_.offheight)
        if image_size > maxsize:
            raise ValueError(f"image_size {image_size} exceeds the model's off-screen buffer; "
                             f"valid sizes: 1..{maxsize}")
        self.physics = physics
        self._domain, self._task = domain, taskdef
        self._reward_fn = None if self.reward_free else taskdef.reward
        self._n_sub_steps = int(round(domain.control_timestep / physics.model.opt.timestep))
        self._obs_state = bool(obs_state)
        self._obs_scale = bool(obs_scale)
        self._pixels = bool(pixels)
        if not (self._pixels or self._obs_state):
            raise ValueError("pixels=False needs obs_state=True (an observation must remain)")
        self._size = int(image_size)
        self._camera_id = camera
        self._camera: Optional[Camera] = None          # created on first render (GL context)
        self._random = np.random.RandomState(seed)

        # --- spaces ---
        native = int(physics.model.nu)
        if native != emb.action_dim:
            raise ValueError(f"embodiment {emb.name!r}: the registry says {emb.action_dim} actuators, "
                             f"the {robot} model has {native}; fix envs/registry.py")
        self._ctrl_offset, self._ctrl_scale = ctrl_affine(
            physics.model.actuator_ctrlrange, physics.model.actuator_ctrllimited.astype(bool))
        self._state_dim = max(DOMAINS[r].state_dim for r in spec.robots)
        if self._obs_state:
            dim = domain.state(physics).shape[0]
            if dim != domain.state_dim:
                raise ValueError(f"{robot} state has {dim} dims, DOMAINS says {domain.state_dim}")
        extra = {}
        if self._obs_scale:
            extra["embodiment_scale"] = gym.spaces.Box(0.0, np.inf, (), np.float32)
        self._build_spaces(native, self._size if self._pixels else None,
                           self._state_dim if self._obs_state else None, **extra)
        self._scale_obs = np.asarray(emb.scale if emb.scale is not None else np.nan, np.float32)
        self._set_info(robot=robot, robot_task=robot_task)

    # ------------------------------------------------------------------------------------------
    @property
    def camera_id(self) -> int:
        return self._camera_id

    def _render_frame(self) -> np.ndarray:
        if self._camera is None:
            self._camera = Camera(self.physics, height=self._size, width=self._size,
                                  camera_id=self._camera_id)
        rgb = self._camera.render()                 # (H, W, 3) view of the camera's own buffer
        return self._keep_frame(rgb.transpose(2, 0, 1))

    def _observe(self) -> Dict[str, np.ndarray]:
        obs = {}
        if self._pixels:
            obs["image"] = self._render_frame()
        obs["embodiment_id"] = self._embodiment_obs()
        if self._obs_state:
            state = self._domain.state(self.physics)
            if state.shape[0] < self._state_dim:      # mixed suites: zero padding to one shape
                state = np.concatenate([state, np.zeros(self._state_dim - state.shape[0],
                                                        np.float32)])
            obs["state"] = state
        if self._obs_scale:
            obs["embodiment_scale"] = self._scale_obs.copy()
        return obs

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is not None:
            self._random = np.random.RandomState(seed)
        with self.physics.reset_context():
            self._task.initialize(self.physics, self._random)
        self._start_episode()
        return self._observe(), self._new_info()

    def step(self, action):
        a = self._checked_action(action)
        native = self.projector.to_native(np.clip(a, -1.0, 1.0))
        ctrl = self._ctrl_offset + self._ctrl_scale * native     # [-1, 1] -> ctrlrange (module doc)
        physics, reward_fn = self.physics, self._reward_fn
        physics.data.ctrl[:] = ctrl
        reward = 0.0
        for _ in range(self._action_repeat):
            physics.step(self._n_sub_steps)
            if reward_fn is not None:
                reward += reward_fn(physics)
        truncated = self._end_step()
        return self._observe(), float(reward), False, truncated, self._new_info()

    def close(self):
        cam, self._camera = self._camera, None
        if cam is not None:
            cam._scene.free()  # noqa: SLF001 (dm_control frees it the same way)
        physics = self.__dict__.pop("physics", None)
        if physics is not None:
            physics.free()
