"""robosuite cross-embodiment suites (PEAC's second benchmark) as gymnasium envs.

Different robot arms on the same manipulation scene: ``robosuite_door`` (Door), ``robosuite_lift``
(Lift) and ``robosuite_peg_in_hole`` (TwoArmPegInHole, two arms of the same type side by side,
``env_configuration="parallel"``). Training embodiments Panda, IIWA, Kinova3 (ids 0-2); unseen Jaco
(id 3). The embodiments and the unified action size are registry data (``envs.registry``); this module
builds one (suite, arm, task) env. Built through :func:`envs.make_env` (kind ``"robosuite"``), which
calls :func:`make_robosuite_env`.

Choices (fixed for every arm, so that only the robot differs):

* Controller: robosuite's ``BASIC`` composite controller (``controllers/config/default/composite/
  basic.json``; it is also the shipped default of Panda, IIWA and Kinova3, and Jaco has none of its
  own): each arm is ``OSC_POSE`` (6-d delta end-effector pose in [-1, 1], 0.05 m / 0.5 rad per step
  at most, kp 150, critically damped) plus its gripper's ``GRIP`` controller (1-d). So Door and Lift
  have 7-d native actions for all four arms; TwoArmPegInHole has no grippers (the peg and the hole
  are the end effectors), so 2 x 6 = 12-d. Native actions are the unified action (``suite.action_dim``)
  sliced by the :class:`envs.actions.ActionProjector` (pad / slice), so any arm with a native size
  up to the unified size works.
* Control at 20 Hz (robosuite's default ``control_freq``; 25 physics steps of 2 ms each).
* Time: a *frame* is one robosuite control step; one agent step repeats the action ``action_repeat``
  frames (rewards summed, one rendered frame). An episode is ``episode_frames`` frames, i.e.
  ``episode_frames // action_repeat`` agent steps, then ``truncated=True`` (never ``terminated``;
  robosuite's own ``done`` is off). ``horizon=`` (agent steps) overrides ``episode_frames``, for small
  test runs. The benchmark's horizon is robosuite's standard 500 control steps (25 s), this module's
  default (with ``action_repeat=1``), used when :func:`envs.make_env` gets neither argument. The
  trainer passes the config's ``env.episode_frames`` / ``env.action_repeat``, whose DMC defaults
  (1000 / 2) would give 1000 control steps, so robosuite runs should set ``env.episode_frames=500``.
* Rewards: robosuite's dense shaped rewards (``reward_shaping=True``, ``reward_scale=1.0``, at most 1
  per control step). ``reward_free=True`` (pre-training): the task reward is never computed (the
  env's ``reward`` method is replaced by a constant 0), reward is always 0.0 and info has neither
  reward nor success. With rewards, ``info["success"]`` is robosuite's ``_check_success()``.
* Observations: ``image``, the ``agentview`` camera at ``image_size`` x ``image_size`` RGB uint8,
  channels first and upright (MuJoCo renders bottom-up, the OpenGL convention; this module renders the
  camera itself, once per agent step, and flips the rows; robosuite's camera observables and its
  global ``IMAGE_CONVENTION`` macro are not used); ``embodiment_id`` (int64, shape ()); with
  ``obs_state=True`` also ``state`` (float32, proprioception, see :func:`proprio_state`).
* Resets are soft (``hard_reset=False``: the model and the render context live as long as the env).
  With robosuite's default ``hard_reset=True`` every reset builds a new render context and the old one
  is garbage-collected later, freeing its GL objects while another context is current; frames then
  intermittently come out as noise. :func:`is_noise_frame` detects such frames.
* Cost: a 64x64 agentview frame takes ~40-90 ms on llvmpipe (reflective floor / table and 4x MSAA,
  robosuite's look, kept by default), a control step ~7-10 ms. ``fast_render=True`` (opt-in, for CPU
  tests and smoke runs) turns reflections and MSAA off: ~15 ms a frame.
* Several envs in one process (the round-robin, in-process mode): robosuite never makes its render
  context current before rendering, so an env renders into whichever context was created last (a blank
  frame). This module makes the env's own context current before every render and frees its GL objects
  with that context current on :meth:`RobosuiteEnv.close`.
* Seeding: robosuite draws every random number (object placement, initial joint noise) from
  ``env.rng``; ``seed`` seeds it at construction and ``reset(seed=s)`` reseeds it in place.
* Logging: robosuite's import-time warnings (no private macro file, robosuite_models, mink) and its
  INFO chatter (controller config paths) are filtered out; its other warnings and errors still show.
  Set ``DREAMER_PEAC_ROBOSUITE_VERBOSE=1`` to see everything.
"""
from __future__ import annotations

import contextlib
import logging
import os
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from envs.base import ClosesOnDelete, EmbodimentEnv, check_frames, check_int
from envs.registry import EmbodimentSpec, SuiteSpec, get_suite
from envs.rendering import chosen_backend, ensure_backend

# registry task name -> robosuite environment class name
TASKS: Mapping[str, str] = {"door": "Door", "lift": "Lift", "peg_in_hole": "TwoArmPegInHole"}
TWO_ARM_TASKS = frozenset({"TwoArmPegInHole"})
CONTROLLER = "BASIC"          # composite controller; arms OSC_POSE + GRIP grippers (see module doc)
CONTROL_FREQ = 20             # Hz
CAMERA = "agentview"
DEFAULT_EPISODE_FRAMES = 500  # control steps per episode (robosuite's standard horizon, 25 s)
DEFAULT_ACTION_REPEAT = 1

_IMPORT_NOISE = ("private macro file", "setup_macros.py", "robosuite_models", "mink")


class _QuietFilter(logging.Filter):
    """Drops robosuite's import-time warnings and its INFO chatter."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return False
        msg = record.getMessage()
        return not any(s in msg for s in _IMPORT_NOISE)


_rs = None  # the robosuite module, imported lazily (after the backend choice)


def _robosuite():
    """Imports robosuite once, after :func:`envs.rendering.ensure_backend` (MUJOCO_GL is read then)."""
    global _rs
    if _rs is None:
        ensure_backend()
        if os.environ.get("DREAMER_PEAC_ROBOSUITE_VERBOSE", "") in ("", "0"):
            logging.getLogger("robosuite_logs").addFilter(_QuietFilter())
        with robosuite_egl_device():
            import robosuite  # noqa: PLC0415
        _rs = robosuite
    return _rs


@contextlib.contextmanager
def robosuite_egl_device():
    """robosuite's EGL picks its device from ``MUJOCO_EGL_DEVICE_ID``, else from ``CUDA_VISIBLE_DEVICES``
    read as an EGL index (robosuite/renderers/context/egl_context.py:36-64), which fails on "" (a
    zero-GPU run), on GPU UUIDs and on an index out of EGL's range, and is another numbering than
    EGL's anyway. So with EGL, ``MUJOCO_EGL_DEVICE_ID`` is always set for it: the device that
    :func:`envs.rendering.assign_egl_device` found for the process's GPU (ensure_backend sets it), else
    0, where MuJoCo's own EGL starts. During the import, robosuite also asserts that this id is a
    substring of ``CUDA_VISIBLE_DEVICES`` (utils/binding_utils.py:29-35, true only when EGL and CUDA
    number alike), so ``CUDA_VISIBLE_DEVICES`` is hidden from that one check and put back at once (the
    import initialises no CUDA; the variable is the same before and after)."""
    if os.environ.get("MUJOCO_GL", "").strip().lower() != "egl":
        yield
        return
    if not os.environ.get("MUJOCO_EGL_DEVICE_ID", "").strip():
        os.environ["MUJOCO_EGL_DEVICE_ID"] = "0"
    visible = os.environ.pop("CUDA_VISIBLE_DEVICES", None)
    try:
        yield
    finally:
        if visible is not None:
            os.environ["CUDA_VISIBLE_DEVICES"] = visible


# ---------------------------------------------------------------------------------------------
# Frame checks
# ---------------------------------------------------------------------------------------------
def _hwc(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[0] in (1, 3, 4) and img.shape[-1] not in (1, 3, 4):
        img = img.transpose(1, 2, 0)          # (C, H, W) -> (H, W, C)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3:
        raise ValueError(f"expected an image (H, W, C) or (C, H, W), got shape {img.shape}")
    return img


def frame_stats(img: np.ndarray) -> Dict[str, float]:
    """Statistics that separate rendered frames from GL garbage (see :func:`is_noise_frame`).

    ``mad``: mean absolute difference between neighbouring pixels (both axes, every channel);
    ``jumps``: share of horizontally neighbouring pixel pairs whose largest channel difference is
    above 96; ``black``: share of near-black pixels (every channel < 8); ``std``: pixel std.
    """
    x = _hwc(img).astype(np.int16)
    dh = np.abs(np.diff(x, axis=1))
    dv = np.abs(np.diff(x, axis=0))
    mad = 0.5 * (float(dh.mean()) if dh.size else 0.0) + 0.5 * (float(dv.mean()) if dv.size else 0.0)
    jumps = float((dh.max(axis=-1) > 96).mean()) if dh.size else 0.0
    black = float((x.max(axis=-1) < 8).mean())
    return {"mad": mad, "jumps": jumps, "black": black, "std": float(x.std())}


# Thresholds, measured on 576 agentview frames of every (task, arm) pair at 32 / 64 / 84 px after
# random actions, and on 39 garbage frames caught with hard_reset=True on EGL and OSMesa:
#   mad:   real <= 16.3 at 64 px (24.3 at 32 px); garbage 6.3 .. 65 (pure noise ~85)
#   jumps: real <= 0.039 at 64 px (0.077 at 32 px); garbage 0.031 .. 0.66
#   black: real <= 0.049 (lit scenes; the black Jaco arm included); garbage 0.10 .. 0.94
# Garbage comes in two kinds: noise over much of the frame (high mad / jumps), and a mostly black
# frame crossed by streaks of noise (black and some jumps).
NOISE_MAD = 30.0
NOISE_JUMPS = 0.10
STREAK_BLACK = 0.20
STREAK_JUMPS = 0.02


def is_noise_frame(img: np.ndarray) -> bool:
    """True for a garbage frame (GL noise), for frames of at least ~32 px.

    A ``std > 0`` check does not catch these: noise has a very high mean absolute difference between
    neighbouring pixels and many large jumps, real frames do not. Accepts (H, W, C) or (C, H, W).
    """
    s = frame_stats(img)
    if s["mad"] > NOISE_MAD or s["jumps"] > NOISE_JUMPS:
        return True
    return s["black"] > STREAK_BLACK and s["jumps"] > STREAK_JUMPS


def is_blank_frame(img: np.ndarray) -> bool:
    """True for an (almost) uniform frame, e.g. one rendered into a context that is not current."""
    x = _hwc(img)
    return float(x.std()) < 2.0 or int(np.unique(x.reshape(-1, x.shape[-1]), axis=0).shape[0]) < 8


# ---------------------------------------------------------------------------------------------
# State
# ---------------------------------------------------------------------------------------------
STATE_JOINTS = 7   # joint blocks are zero-padded to this many joints (all four arms have 7)


def _quat_wxyz(mat: np.ndarray) -> np.ndarray:
    import mujoco  # noqa: PLC0415
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, np.float64).reshape(9))
    return q if q[0] >= 0 else -q


def proprio_state(env) -> np.ndarray:
    """Proprioception of every arm of a robosuite env, float32, the same size for every 7-DoF arm.

    Per arm: cos(q), sin(q), dq (each zero-padded to ``STATE_JOINTS`` joints), end-effector position
    (3) and orientation (quaternion wxyz, 4), and, when the arm has a gripper, its opening (1: the mean
    of its joints' positions, each mapped to [-1, 1] by the joint's range; grippers differ in joint
    count, so their raw joints are not used). Door / Lift: 29; TwoArmPegInHole: 2 x 28.
    """
    sim = env.sim
    model, data = sim.model, sim.data
    parts: List[np.ndarray] = []
    for robot in env.robots:
        q = data.qpos[robot._ref_joint_pos_indexes]      # noqa: SLF001
        dq = data.qvel[robot._ref_joint_vel_indexes]     # noqa: SLF001
        n = max(STATE_JOINTS, q.shape[0])
        for block in (np.cos(q), np.sin(q), dq):
            padded = np.zeros(n)
            padded[:block.shape[0]] = block
            parts.append(padded)
        for arm in robot.arms:
            site = robot.eef_site_id[arm]
            parts.append(np.asarray(data.site_xpos[site], np.float64))
            parts.append(_quat_wxyz(data.site_xmat[site]))
            idx = robot._ref_gripper_joint_pos_indexes.get(arm)   # noqa: SLF001
            if idx:
                jids = [model.joint_name2id(j) for j in robot.gripper_joints[arm]]
                lo, hi = model.jnt_range[jids, 0], model.jnt_range[jids, 1]
                span = np.where(hi > lo, hi - lo, 1.0)
                g = 2.0 * (data.qpos[idx] - lo) / span - 1.0
                parts.append(np.array([float(np.mean(g))]))
    return np.concatenate(parts).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Construction
# ---------------------------------------------------------------------------------------------
OSC_FRAMES = ("base", "world")           # the frame of the arms' OSC_POSE deltas (robosuite 1.5 input_ref_frame)
TWO_ARM_LAYOUTS = {"parallel": "parallel", "opposed": "single-arm-opposed"}


def robosuite_kwargs(env_name: str, robot: str, seed: Optional[int], image_size: int,
                     episode_frames: int, reward_shaping: bool = True, osc_frame: str = "base",
                     two_arm_layout: str = "parallel") -> dict:
    """The ``robosuite.make`` arguments this module uses (also used by the raw benchmark)."""
    return dict(_base_kwargs(env_name, robot, osc_frame, two_arm_layout), camera_heights=image_size,
                camera_widths=image_size, reward_shaping=reward_shaping, horizon=int(episode_frames), seed=seed)


def controller_config(robot: str, osc_frame: str = "base") -> dict:
    """robosuite's BASIC composite controller config, restricted to the parts ``robot`` has.

    (BASIC lists both arms, torso, head, base and legs; robosuite warns about every part a robot
    lacks, at every construction. A fixed-base arm keeps its arms only.)
    """
    _robosuite()
    from robosuite.controllers import load_composite_controller_config  # noqa: PLC0415
    from robosuite.models.robots.robot_model import REGISTERED_ROBOTS  # noqa: PLC0415
    from robosuite.robots import ROBOT_CLASS_MAPPING, FixedBaseRobot  # noqa: PLC0415
    cfg = load_composite_controller_config(controller=CONTROLLER)
    if ROBOT_CLASS_MAPPING.get(robot) is FixedBaseRobot and robot in REGISTERED_ROBOTS:
        arms = set(REGISTERED_ROBOTS[robot].arms)
        cfg["body_parts"] = {k: v for k, v in cfg["body_parts"].items() if k in arms}
    for part in cfg["body_parts"].values():
        if part.get("type") == "OSC_POSE":
            part["input_ref_frame"] = osc_frame
    return cfg


def _base_kwargs(env_name: str, robot: str, osc_frame: str = "base", two_arm_layout: str = "parallel") -> dict:
    if osc_frame not in OSC_FRAMES:
        raise ValueError(f"osc_frame={osc_frame!r} is not one of {list(OSC_FRAMES)}")
    if two_arm_layout not in TWO_ARM_LAYOUTS:
        raise ValueError(f"two_arm_layout={two_arm_layout!r} is not one of {list(TWO_ARM_LAYOUTS)}")
    two_arm = env_name in TWO_ARM_TASKS
    kw = dict(robots=[robot, robot] if two_arm else robot,
              controller_configs=controller_config(robot, osc_frame),
              has_renderer=False, has_offscreen_renderer=True, use_camera_obs=False,
              camera_names=CAMERA, reward_scale=1.0, control_freq=CONTROL_FREQ,
              ignore_done=True, hard_reset=False)
    if two_arm:
        kw["env_configuration"] = TWO_ARM_LAYOUTS[two_arm_layout]
    return kw


def make_robosuite_env(suite_spec, embodiment_spec, task: str, seed: Optional[int] = 0,
                       image_size: int = 64, reward_free: bool = False, obs_state: bool = False,
                       **kw) -> "RobosuiteEnv":
    """One robosuite embodiment env (see the module doc and docs/contracts.md).

    ``suite_spec``: a robosuite :class:`SuiteSpec` (or its name); ``embodiment_spec``: an
    :class:`EmbodimentSpec` of it (or its id). Keywords: ``action_repeat`` (1), ``episode_frames``
    (500 control steps), ``horizon`` (agent steps; overrides episode_frames), ``shadowsize`` (0: the
    model's own), ``camera`` ("agentview"), ``reward_shaping`` (True), ``fast_render`` (False; True
    turns off reflections and multisample anti-aliasing: ~3x faster frames on a CPU, a different
    look, so not for the benchmark's numbers), ``render_mode``, ``osc_frame`` ("base": the arm
    deltas in the robot's base frame, robosuite 1.5's default; "world": in the world frame, as robosuite
    1.4 and RL-ViGen's DrQ runs) and ``two_arm_layout`` ("parallel", or "opposed": robosuite's default
    single-arm-opposed, the arms facing each other, as RL-ViGen's TwoArmPegInHole).
    """
    return RobosuiteEnv(suite_spec, embodiment_spec, task, seed=seed, image_size=image_size,
                        reward_free=reward_free, obs_state=obs_state, **kw)


class RobosuiteEnv(ClosesOnDelete, EmbodimentEnv):
    """A robosuite (task, arm) pair as a gymnasium env (the common frame: envs/base.py). Built by
    :func:`envs.make_env`."""

    def __init__(self, suite, embodiment, task: str, seed: Optional[int] = 0,
                 image_size: int = 64, reward_free: bool = False, obs_state: bool = False,
                 action_repeat: int = DEFAULT_ACTION_REPEAT,
                 episode_frames: int = DEFAULT_EPISODE_FRAMES, horizon: Optional[int] = None,
                 shadowsize: int = 0, camera: str = CAMERA, reward_shaping: bool = True,
                 fast_render: bool = False, render_mode: Optional[str] = "rgb_array",
                 osc_frame: str = "base", two_arm_layout: str = "parallel"):
        spec = suite if isinstance(suite, SuiteSpec) else get_suite(suite)
        if spec.kind != "robosuite":
            raise ValueError(f"suite {spec.name!r} is not a robosuite suite; robosuite suites: "
                             f"{[n for n in _suite_names() if get_suite(n).kind == 'robosuite']}")
        spec.check_task(task)
        if task not in TASKS:
            raise ValueError(f"unknown robosuite task {task!r}; valid tasks: {sorted(TASKS)}")
        # an EmbodimentSpec outside the suite's table (another robosuite arm) is allowed
        emb = embodiment if isinstance(embodiment, EmbodimentSpec) else spec.embodiment(embodiment)
        image_size = check_int("image_size", image_size, 1)
        action_repeat = check_int("action_repeat", action_repeat, 1)
        if horizon is not None:
            horizon = check_int("horizon", horizon, 1)
            episode_frames = horizon * action_repeat
        episode_frames = check_int("episode_frames", episode_frames, 1)
        check_frames(action_repeat, episode_frames)
        shadowsize = check_int("shadowsize", shadowsize, 0)
        if not isinstance(camera, str) or not camera:
            raise ValueError(f"camera must be a camera name such as {CAMERA!r}, got {camera!r}")

        rs = _robosuite()
        robot = emb.robot or emb.name
        if robot not in rs.ALL_ROBOTS:
            raise ValueError(f"unknown robot arm {robot!r} (embodiment {emb.id} of suite "
                             f"{spec.name!r}); robosuite robots: {sorted(rs.ALL_ROBOTS)}")
        env_name = TASKS[task]

        self._setup(spec, emb, task, reward_free, render_mode,
                    chosen_backend() or os.environ.get("MUJOCO_GL"), action_repeat, episode_frames)
        self.robot, self.env_name, self.camera = robot, env_name, camera
        self._size = image_size
        self._obs_state = bool(obs_state)

        kwargs = robosuite_kwargs(env_name, robot, seed, image_size, episode_frames,
                                  reward_shaping=reward_shaping, osc_frame=osc_frame,
                                  two_arm_layout=two_arm_layout)
        env = rs.make(env_name, **kwargs)
        self._env = env
        if camera not in env.sim.model.camera_names:
            names = list(env.sim.model.camera_names)
            self.close()
            raise ValueError(f"unknown camera {camera!r} for {env_name}; valid cameras: {names}")
        self._camera_id = env.sim.model.camera_name2id(camera)
        # robosuite computes its (state) observables at every physics sub-step; none is used here
        for name in list(env.observation_names):
            env.modify_observable(name, "enabled", False)
        if self.reward_free:
            env.reward = lambda action=None: 0.0      # the task reward is never computed
        self.fast_render = bool(fast_render)
        if shadowsize or self.fast_render:
            vis = env.sim.model._model.vis   # noqa: SLF001
            if shadowsize:
                vis.quality.shadowsize = shadowsize
            if self.fast_render:
                vis.quality.offsamples = 0          # no multisample anti-aliasing
            self._rebuild_render_context()
        if self.fast_render:
            import mujoco  # noqa: PLC0415
            self._render_context().scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0

        # --- spaces ---
        self.native_action_dim = int(env.action_dim)
        low, high = env.action_spec
        self._native_low = np.asarray(low, np.float64)
        self._native_high = np.asarray(high, np.float64)
        self._build_spaces(self.native_action_dim, image_size,
                           proprio_state(env).shape[0] if self._obs_state else None)
        self._set_info(robot=robot)

    # ------------------------------------------------------------------------------------------
    @property
    def unwrapped_robosuite(self):
        """The underlying robosuite environment."""
        return self._env

    @property
    def sim(self):
        return self._env.sim

    def _render_context(self):
        ctx = self._env.sim._render_context_offscreen   # noqa: SLF001
        if ctx is None:
            raise RuntimeError("the robosuite env has no off-screen render context")
        return ctx

    def _rebuild_render_context(self) -> None:
        ctx = self._render_context()
        ctx.gl_ctx.make_current()
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()   # noqa: SLF001

    def render_raw(self) -> np.ndarray:
        """The camera as MuJoCo renders it: (H, W, 3) uint8, bottom-up (OpenGL convention)."""
        ctx = self._render_context()
        ctx.gl_ctx.make_current()      # another env of this process may own the current context
        return self._env.sim.render(width=self._size, height=self._size, camera_name=self.camera)

    def _observe(self) -> Dict[str, np.ndarray]:
        image = self._keep_frame(self.render_raw()[::-1].transpose(2, 0, 1))   # upright, channels first
        obs = {"image": image, "embodiment_id": self._embodiment_obs()}
        if self._obs_state:
            obs["state"] = proprio_state(self._env)
        return obs

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is not None:
            # robosuite's samplers and robots hold references to env.rng: reseed it in place
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self._env.reset()
        self._start_episode()
        return self._observe(), self._new_info()

    def step(self, action):
        a = self._checked_action(action)
        native = np.clip(self.projector.to_native(np.clip(a, -1.0, 1.0)),
                         self._native_low, self._native_high)
        env = self._env
        reward = 0.0
        for _ in range(self._action_repeat):
            _, r, _, _ = env.step(native)
            reward += float(r)
        truncated = self._end_step()
        info = self._new_info()
        if self.reward_free:
            reward = 0.0
        else:
            info["success"] = bool(env._check_success())   # noqa: SLF001
        return self._observe(), float(reward), False, truncated, info

    def close(self):
        env = self.__dict__.pop("_env", None)
        if env is None:
            return
        sim = getattr(env, "sim", None)
        ctx = getattr(sim, "_render_context_offscreen", None) if sim is not None else None
        if ctx is not None:
            # free the GL objects with this env's own context current (not whichever is current when
            # the garbage collector gets to the context), then the context itself
            try:
                ctx.gl_ctx.make_current()
                ctx.con.free()
            finally:
                ctx.gl_ctx.free()
        env.close()


def _suite_names() -> Sequence[str]:
    from envs.registry import SUITES  # noqa: PLC0415
    return list(SUITES)
