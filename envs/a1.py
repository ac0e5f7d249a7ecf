"""A1-disabled on MuJoCo: a Unitree A1 quadruped with one failed joint, as a gymnasium env.

The PEAC paper's A1-disabled benchmark (Sec. 5, appendix "Isaacgym"; run in Isaac Gym there) rebuilt on
MuJoCo so that it runs on any machine. Built through :func:`envs.make_env` (suite kind ``"a1"``),
which calls :func:`make_a1_env`. The tasks, terrains, rewards and falls are :mod:`envs.a1_tasks`.

Robot (one builder, :func:`build_spec`, for this env and the batched env of :mod:`envs.a1_batch`): the
A1 URDF shipped in the ``pybullet==3.2.7`` wheel (``pybullet_data/a1/``; see :func:`asset_dir`), compiled
by MuJoCo through :class:`mujoco.MjSpec`, then edited in the spec as Robot Parkour Learning's A1 is set
(github:ZiwenZhuang/parkour at 96317ac, ``a1_field_config.py``; docs/a1.md lists every value):

* a free joint on the trunk; joints keep the URDF's ranges, no passive damping, friction or armature
  (the reference's ``armature = 0``); no self-collision (the reference's ``self_collisions = 1``): robot
  geoms have contype 1, conaffinity 0, the terrain contype 0, conaffinity 1;
* 12 position actuators, one per joint (FR, FL, RR, RL legs; hip, thigh, calf each), force
  ``tau = KP (q_target - q) - KD qdot`` with KP = 50 N m/rad, KD = 1 N m s/rad and no force limit:
  the reference clips the *target* once per 50 Hz step so that the torque at the current q, qdot is
  within +-TORQUE_LIMIT = 25 N m (:func:`torque_clipped_targets`) and leaves the final torque unclipped;
* semi-implicit Euler at 5 ms (the actuator forces are explicit, as the reference's PD torques computed
  at every 5 ms physics step); a ``touch`` sensor on a site around the trunk box (base contact);
* the scene: this env's floor plane (checker texture), a directional light, a ``home`` keyframe (the
  default pose, feet on the floor), a camera ``track`` that follows the trunk (MuJoCo's ``track``
  mode: fixed offset and orientation in the world frame) from behind-left, and ``MAX_BOXES`` box geoms
  for the obstacles (:mod:`envs.a1_tasks`), moved and resized in place on every reset (``geom_pos`` /
  ``geom_quat`` / ``geom_size`` and the broad-phase bounds ``geom_rbound`` / ``geom_aabb``, which is
  what compiling a box of that size gives, see the tests); unused boxes are parked below the floor.
  MuJoCo's collision mid-phase is off (its bounding-volume tree would still hold the compiled boxes).
  ``scene="track"`` builds the batched env's scene instead: a height-field window and two crawl bars.

Failed joint (embodiment ``i`` fails joint ``i``): its actuator's gain and bias parameters are zero,
so the actuator force is exactly 0 whatever the action (ctrl = 0 would NOT be a failure: a position
actuator then drives the joint to 0 at full torque). The joint has no passive torque either, so it
swings freely, as in the paper's appendix ("the torque output of this joint is always 0").

Control: actions a in [-1, 1]^12 set the joint targets ``q_target = HOME + clip(ACTION_SCALE a, torque
rule)`` (ACTION_SCALE = 0.5 rad, HOME the reference's default pose), held for ``SUBSTEPS`` = 4 physics
steps of 5 ms: one control step at 50 Hz. An agent step repeats the action ``action_repeat`` control
steps (default 1: the ``configs/suite/a1_disabled.yaml`` setting; rewards summed; one frame rendered
per agent step). An episode is ``episode_frames`` control steps (default 1000: 20 s), then
``truncated=True``; a fall (:func:`envs.a1_tasks.fell`) ends it earlier with ``terminated=True``.

Observations: ``image`` (3, S, S) uint8 from the ``track`` camera; ``embodiment_id``; with
``obs_state=True`` also ``state`` float32 (45,): joint positions minus HOME (12), joint velocities
(12), gravity in the trunk frame (3), trunk linear and angular velocity in the trunk frame (3 + 3),
the previous action (12). The failed joint is not in the observation. (The batched env observes the
reference's 48 proprioceptive values instead, :mod:`envs.a1_batch`.)

Terrain: the task's own (:data:`envs.a1_tasks.TERRAINS`, the box layouts of the Dreamer suites);
``reward_free=True`` (pre-training) uses the pre-training terrain, flat ground with random steps, bars
and slots, whatever the task; ``terrain=`` overrides both. Reward: the shaped reward of
:func:`envs.a1_tasks.reward` (the reference's reward terms need its barrier tracks and velocity
commands: the batched env).

Look: the fast look by default (the collision primitives only, no shadows, no reflections, no
multisample anti-aliasing): ~5 ms a 64x64 frame on a CPU (``benchmarks/a1_render.py``).
``meshes=True`` renders the URDF's visual meshes instead (pictures; ~75k triangles, slower).
"""
from __future__ import annotations

import atexit
import importlib.util
import os
import re
import weakref
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np

from envs import a1_tasks as T
from envs.base import ClosesOnDelete, EmbodimentEnv, check_frames, check_int
from envs.registry import EmbodimentSpec, SuiteSpec, get_suite
from envs.rendering import chosen_backend, ensure_backend

LEGS = ("FR", "FL", "RR", "RL")
PARTS = ("hip", "thigh", "calf")
URDF_PARTS = ("hip", "upper", "lower")            # the URDF's joint names: FR_upper_joint, ...
JOINT_NAMES = tuple(f"{leg}_{p}_joint" for leg in LEGS for p in URDF_PARTS)
JOINT_LABELS = tuple(f"{leg}_{p}" for leg in LEGS for p in PARTS)   # FR_hip, FR_thigh, ...
NUM_JOINTS = 12
# The reference's default pose (a1_config.py: hips +-0.1 (left +), thighs 0.8 front / 1.0 rear, calves
# -1.5), in this model's joint order FR, FL, RR, RL (the reference's is FL, FR, RL, RR)
HOME = np.array([-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5])
KP, KD = 50.0, 1.0                                # N m/rad, N m s/rad (a1_field_config.py)
KV = KD
TORQUE_LIMIT = 25.0                               # N m: the target clip's bound (torque_limits = 25)
ARMATURE = 0.0                                    # the reference's armature
ACTION_SCALE = 0.5                                # rad per unit action
TIMESTEP = 0.005                                  # s
SUBSTEPS = 4                                      # 4 x 5 ms = 20 ms: 50 Hz control
CONTROL_DT = TIMESTEP * SUBSTEPS
DEFAULT_ACTION_REPEAT = 1
DEFAULT_EPISODE_FRAMES = 1000                     # control steps (20 s)
CAMERA = "track"
CAMERA_OFFSET = (-1.0, 0.6, 0.6)                  # from the trunk, world frame (behind, left, up)
CAMERA_LOOK_AT = (0.6, 0.0, -0.2)                 # the point it looks at, from the trunk
CAMERA_FOVY = 60.0
TOUCH_SENSOR = "trunk_touch"                      # normal force of the trunk's contacts (N)
NUM_CRAWL_BARS = 2                                # bar boxes of the batched env's window
INIT_NOISE = 0.05                                 # rad, uniform noise on the home joint angles
TRUNK_RGBA = [0.12, 0.12, 0.14, 1.0]
LEG_RGBA = [0.95, 0.50, 0.10, 1.0]
PARK_Z = -20.0                                    # unused obstacle boxes wait here
STATE_DIM = 45

PIP_HINT = ("the A1 model comes with the pybullet wheel (in setup.cfg's install_requires): "
            "pip install 'pybullet==3.2.7'")


class A1AssetError(RuntimeError):
    """The A1 URDF (pybullet_data/a1/a1.urdf) is not installed."""


def asset_dir() -> Path:
    """The folder holding ``a1.urdf`` and its meshes (``pybullet_data/a1``), without importing pybullet."""
    found = importlib.util.find_spec("pybullet_data")
    if found is None or not found.submodule_search_locations:
        raise A1AssetError(f"pybullet_data is not installed; {PIP_HINT}")
    d = Path(list(found.submodule_search_locations)[0]) / "a1"
    if not (d / "a1.urdf").is_file():
        raise A1AssetError(f"{d / 'a1.urdf'} is missing; {PIP_HINT}")
    return d


def _mujoco():
    """The mujoco module, imported after the rendering backend choice (MUJOCO_GL is read at import),
    also by physics-only code, so that a later env of the same process can still render."""
    ensure_backend()
    import mujoco  # noqa: PLC0415
    return mujoco


def assets_available() -> bool:
    try:
        asset_dir()
        return True
    except A1AssetError:
        return False


# ---------------------------------------------------------------------------------------------
# Scene
# ---------------------------------------------------------------------------------------------
def _look_quat(offset: Sequence[float], look_at: Sequence[float]) -> np.ndarray:
    """Quaternion (w, x, y, z) of a camera at ``offset`` looking at ``look_at`` (its -z axis), with
    the image's up direction in the world's vertical plane."""
    fwd = np.asarray(look_at, float) - np.asarray(offset, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rot = np.stack([right, up, -fwd], axis=1)      # columns: camera x, y, z in the world frame
    mujoco = _mujoco()
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, rot.reshape(9))
    return q


def _roll_quat(roll: float) -> np.ndarray:
    return np.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])


def home_height(meshes: bool = False) -> float:
    """Trunk height at which the home pose's feet touch the floor (computed once per process)."""
    global _HOME_Z
    if _HOME_Z is None:
        mujoco = _mujoco()
        spec = _robot_spec(meshes=False)
        spec.body("trunk").add_freejoint(name="root")
        m = spec.compile()
        d = mujoco.MjData(m)
        d.qpos[7:] = HOME
        d.qpos[2] = 1.0
        mujoco.mj_kinematics(m, d)
        low = min(d.geom_xpos[g, 2] - m.geom_rbound[g] for g in range(m.ngeom)
                  if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE)   # the four toe spheres
        _HOME_Z = float(1.0 - low + 1e-4)
    return _HOME_Z


_HOME_Z: Optional[float] = None


def _robot_spec(meshes: bool):
    mujoco = _mujoco()
    d = asset_dir()
    urdf = d / "a1.urdf"
    if not meshes:
        return mujoco.MjSpec.from_file(str(urdf))     # URDF default: visual elements discarded
    text = urdf.read_text()
    ext = f'<mujoco><compiler discardvisual="false" meshdir="{d}/"/></mujoco>'
    text, n = re.subn(r"(<robot[^>]*>)", lambda mt: mt.group(1) + ext, text, count=1)
    if n != 1:
        raise A1AssetError(f"{urdf} has no <robot> element")
    return mujoco.MjSpec.from_string(text)


def torque_clipped_targets(actions_scaled: np.ndarray, q_rel: np.ndarray, qd: np.ndarray,
                           strength=1.0) -> np.ndarray:
    """The reference's joint targets minus HOME (``legged_robot_noisy.py``
    ``clip_position_action_by_torque_limit``): the scaled action is clipped so that the PD torque at the
    current joint state, ``KP (scaled - q_rel) - KD qd``, is within +-TORQUE_LIMIT, then multiplied by
    the motor strength (domain randomisation; 1 without it). All arrays broadcast: (..., 12)."""
    low = (-TORQUE_LIMIT + KD * qd) / KP + q_rel
    high = (TORQUE_LIMIT + KD * qd) / KP + q_rel
    return strength * np.clip(actions_scaled, low, high)


def pd_torques(targets: np.ndarray, q: np.ndarray, qd: np.ndarray,
               working: Optional[np.ndarray] = None) -> np.ndarray:
    """The actuators' torques ``KP (targets - q) - KD qd`` (the position actuators' law); ``working``
    (..., 12) is 0 for a failed joint (its torque is exactly 0) and 1 otherwise."""
    tau = KP * (targets - q) - KD * qd
    return tau if working is None else tau * working


class LegKinematics:
    """Forward kinematics of the trunk, the 4 thighs and the 4 calves for N robots at once (numpy),
    from the compiled model's body offsets and joint axes (a chain trunk -> hip (x axis) -> thigh
    (y) -> calf (y) per leg, every body frame unrotated at q = 0; checked against mj_kinematics in
    the tests)."""

    def __init__(self, model):
        mujoco = _mujoco()
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_{p}")
               for leg in LEGS for p in ("hip", "upper", "lower")]
        if not np.allclose(model.body_quat[ids], [1, 0, 0, 0]):
            raise ValueError("LegKinematics expects unrotated leg body frames")
        self.offsets = model.body_pos[ids].reshape(4, 3, 3)          # (leg, hip/thigh/calf, xyz)
        axes = model.jnt_axis[model.body_jntadr[ids]].reshape(4, 3, 3)
        if not (np.allclose(axes[:, 0], [1, 0, 0]) and np.allclose(axes[:, 1:], [0, 1, 0])):
            raise ValueError("LegKinematics expects hip axes x and thigh / calf axes y")

    @staticmethod
    def quat_to_mat(quat: np.ndarray) -> np.ndarray:
        """(N, 3, 3) rotations of (N, 4) unit quaternions (w, x, y, z)."""
        w, x, y, z = (quat[:, i] for i in range(4))
        return np.stack([
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)

    def frames(self, qpos: np.ndarray):
        """(positions, rotations) of the trunk (N, 3) / (N, 3, 3), thighs and calves (N, 4, 3) /
        (N, 4, 3, 3), from qpos (N, 19)."""
        pos, rot = qpos[:, :3], self.quat_to_mat(qpos[:, 3:7])
        q = qpos[:, 7:19].reshape(-1, 4, 3)
        c, s = np.cos(q), np.sin(q)
        one, zero = np.ones_like(c[..., 0]), np.zeros_like(c[..., 0])

        def rx(i):
            return np.stack([one, zero, zero, zero, c[..., i], -s[..., i], zero, s[..., i], c[..., i]],
                            axis=-1).reshape(*c.shape[:2], 3, 3)

        def ry(i):
            return np.stack([c[..., i], zero, s[..., i], zero, one, zero, -s[..., i], zero, c[..., i]],
                            axis=-1).reshape(*c.shape[:2], 3, 3)

        r_hip = rot[:, None] @ rx(0)
        p_hip = pos[:, None] + np.einsum("nij,lj->nli", rot, self.offsets[:, 0])
        r_thigh = r_hip @ ry(1)
        p_thigh = p_hip + np.einsum("nlij,lj->nli", r_hip, self.offsets[:, 1])
        r_calf = r_thigh @ ry(2)
        p_calf = p_thigh + np.einsum("nlij,lj->nli", r_thigh, self.offsets[:, 2])
        return (pos, rot), (p_thigh, r_thigh), (p_calf, r_calf)


def _add_robot(spec, failed_joint: Optional[int], meshes: bool) -> float:
    """The robot part of :func:`build_spec` (module doc); returns the trunk's home height."""
    mujoco = _mujoco()
    trunk = spec.body("trunk")
    trunk.add_freejoint(name="root")
    z0 = home_height()
    trunk.pos = [0.0, 0.0, z0]
    for g in list(spec.geoms):
        body = g.parent.name if g.parent is not None else ""
        if body == "imu_link":
            spec.delete(g)          # a 1 mm marker box
            continue
        if body in ("world", ""):
            continue
        g.rgba = TRUNK_RGBA if body == "trunk" else LEG_RGBA
        g.contype, g.conaffinity = 1, 0             # touches the terrain, never itself
        if meshes and g.type != mujoco.mjtGeom.mjGEOM_MESH:
            g.group = 3             # collision primitives hidden behind the visual meshes
    box = next(g for g in spec.geoms if g.parent is not None and g.parent.name == "trunk"
               and g.type == mujoco.mjtGeom.mjGEOM_BOX)
    site = trunk.add_site(name=TOUCH_SENSOR, type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[float(v) * 1.05 for v in box.size], pos=list(box.pos), group=4)
    spec.add_sensor(name=TOUCH_SENSOR, type=mujoco.mjtSensor.mjSENS_TOUCH,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site.name)
    for j, name in enumerate(JOINT_NAMES):
        jnt = spec.joint(name)
        jnt.armature = ARMATURE
        jnt.damping = [0.0, 0.0, 0.0]
        jnt.frictionloss = 0.0
        act = spec.add_actuator(name=JOINT_LABELS[j], target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=KP, kv=KD)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        if failed_joint is not None and j == int(failed_joint):
            act.gainprm = [0.0] * len(act.gainprm)     # force = gain * ctrl + bias = 0
            act.biasprm = [0.0] * len(act.biasprm)
    return z0


def build_spec(failed_joint: Optional[int], floor_z: float = 0.0, meshes: bool = False,
               image_size: int = 64, scene: str = "boxes", hfield_samples: int = 81,
               hfield_scale: float = 0.025, hfield_top: float = 2.0):
    """The MjSpec of the scene (module doc); ``failed_joint``: index in JOINT_NAMES, or None.

    ``scene="boxes"``: this env's floor and obstacle boxes. ``scene="track"``: the batched env's
    (:mod:`envs.a1_batch`): a height field ``terrain`` of ``hfield_samples`` x ``hfield_samples``
    samples ``hfield_scale`` m apart and ``hfield_top`` m of height range (a window of the barrier
    tracks, moved with the robot) and
    NUM_CRAWL_BARS boxes ``bar<i>`` that collide with nothing (the reference's virtual crawl bars)."""
    mujoco = _mujoco()
    if failed_joint is not None and not 0 <= int(failed_joint) < NUM_JOINTS:
        raise ValueError(f"failed_joint must be in 0..{NUM_JOINTS - 1} or None, got {failed_joint!r}")
    if scene not in ("boxes", "track"):
        raise ValueError(f"scene must be 'boxes' or 'track', got {scene!r}")
    spec = _robot_spec(meshes)
    # the URDF parser has already dropped (or, with meshes, kept) the visual geoms; compiling with
    # discardvisual would also drop this scene's materials and textures
    spec.compiler.discardvisual = False
    spec.modelname = "a1_disabled"
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    # The obstacle boxes / the height-field window are moved in place (place_boxes, the batched
    # env's window). The mid-phase would prune them with the bounding-volume tree compiled for their
    # first place (the robot then walks through them), so it is off; with a few static geoms and 1-2
    # geoms per robot body it saves nothing here.
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    vis = spec.visual
    vis.quality.shadowsize = 0              # no shadow map
    vis.quality.offsamples = 0              # no multisample anti-aliasing
    vis.quality.numslices = 12              # coarser cylinders / spheres (default 28 x 16)
    vis.quality.numstacks = 8
    vis.quality.numquads = 1                # one quad per plane (no point lights to shade it finely)
    vis.global_.offwidth = int(image_size)  # the off-screen buffer is the frame: nothing else to clear
    vis.global_.offheight = int(image_size)
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.45, 0.45, 0.45]
    vis.headlight.specular = [0.0, 0.0, 0.0]

    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=64, height=64,
                     rgb1=[0.25, 0.32, 0.40], rgb2=[0.42, 0.50, 0.58])
    floor_mat = spec.add_material(name="grid", texrepeat=[2.0, 2.0], texuniform=True,
                                  reflectance=0.0)
    roles = list(floor_mat.textures)
    roles[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    floor_mat.textures = roles
    spec.add_material(name="obstacle", rgba=[0.80, 0.70, 0.45, 1.0], reflectance=0.0)
    spec.add_material(name="pit", rgba=[0.12, 0.10, 0.10, 1.0], reflectance=0.0)

    world = spec.worldbody
    world.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, 0, 4],
                    dir=[0.3, 0.2, -1.0], castshadow=False, diffuse=[0.6, 0.6, 0.6])
    if scene == "boxes":
        world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[60.0, 60.0, 0.1],
                       pos=[0.0, 0.0, float(floor_z)], material="grid" if floor_z == 0 else "pit",
                       contype=0, conaffinity=1)
        for i in range(T.MAX_BOXES):
            world.add_geom(name=f"box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.01, 0.01],
                           pos=[0.0, 0.0, PARK_Z], material="obstacle", contype=0, conaffinity=1)
    else:
        n = check_int("hfield_samples", hfield_samples, 3)
        half = (n - 1) * float(hfield_scale) / 2
        hf = spec.add_hfield(name="terrain", nrow=n, ncol=n, size=[half, half, float(hfield_top), 0.5])
        hf.userdata = [0.0] * (n * n)
        world.add_geom(name="terrain", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                       material="grid", contype=0, conaffinity=1)
        for i in range(NUM_CRAWL_BARS):
            world.add_geom(name=f"bar{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.01, 0.01],
                           pos=[0.0, 0.0, PARK_Z], material="obstacle", rgba=[0.8, 0.7, 0.45, 0.5],
                           contype=0, conaffinity=0)

    z0 = _add_robot(spec, failed_joint, meshes)
    spec.body("trunk").add_camera(name=CAMERA, mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACK,
                                  pos=list(CAMERA_OFFSET),
                                  quat=list(_look_quat(CAMERA_OFFSET, CAMERA_LOOK_AT)),
                                  fovy=CAMERA_FOVY)
    spec.add_key(name="home", qpos=[0.0, 0.0, z0, 1.0, 0.0, 0.0, 0.0] + list(HOME), ctrl=list(HOME))
    return spec


def place_boxes(model, box_ids: Sequence[int], layout: T.Layout) -> None:
    """Moves / resizes the obstacle geoms in place to ``layout`` (unused ones are parked).

    Platforms (the leap task's ground) get the floor's look, every other box the obstacle look."""
    mujoco = _mujoco()
    if len(layout.boxes) > len(box_ids):
        raise ValueError(f"layout has {len(layout.boxes)} boxes; the scene has {len(box_ids)}")
    mats = {k: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, k) for k in ("grid", "obstacle")}
    for k, gid in enumerate(box_ids):
        if k < len(layout.boxes):
            b = layout.boxes[k]
            pos, half, quat = np.asarray(b.pos), np.asarray(b.half), _roll_quat(b.roll)
            model.geom_matid[gid] = mats["grid" if b.kind == "platform" else "obstacle"]
        else:
            pos, half, quat = np.array([0.0, 0.0, PARK_Z]), np.full(3, 0.01), _roll_quat(0.0)
        model.geom_pos[gid] = pos
        model.geom_quat[gid] = quat
        model.geom_size[gid] = half
        model.geom_rbound[gid] = float(np.linalg.norm(half))   # a box's bounding sphere
        model.geom_aabb[gid] = np.concatenate([np.zeros(3), half])   # local centre, half sizes


def proprio_state(model, data, prev_action: np.ndarray, trunk_id: int) -> np.ndarray:
    """(45,) float32: q - HOME, qdot, gravity in the trunk frame, trunk v and omega (trunk frame),
    the previous action."""
    rot = data.xmat[trunk_id].reshape(3, 3)           # trunk -> world
    gravity = rot.T @ np.array([0.0, 0.0, -1.0])
    v_body = rot.T @ data.qvel[0:3]                   # free joint: world-frame linear velocity
    omega = data.qvel[3:6]                            # free joint: angular velocity, local frame
    return np.concatenate([data.qpos[7:] - HOME, data.qvel[6:], gravity, v_body, omega,
                           np.asarray(prev_action, np.float64)]).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Env
# ---------------------------------------------------------------------------------------------
_LIVE: "weakref.WeakSet[A1Env]" = weakref.WeakSet()
_EXIT_HOOK = False


def _close_live() -> None:
    """Frees the renderers before the interpreter tears down the GL modules (else noise on exit).

    Registered when the first renderer is made, i.e. after mujoco's GL module registered its own exit
    hook (which terminates the EGL display); exit hooks run last-in first-out, so this one runs first."""
    for env in list(_LIVE):
        try:
            env.close()
        except Exception:   # noqa: BLE001 (best effort at exit: the GL driver may be gone)
            pass


def make_a1_env(suite_spec, embodiment, task: str, **kw) -> "A1Env":
    """One A1-disabled env (see the module doc and docs/contracts.md)."""
    return A1Env(suite_spec, embodiment, task, **kw)


class A1Env(ClosesOnDelete, EmbodimentEnv):
    """A1 with one failed joint on one task (module doc; the common frame: envs/base.py). Built by
    :func:`envs.make_env`."""

    _ENDED = "after the episode ended"      # a fall or the step limit

    def __init__(self, suite, embodiment, task: str, seed: Optional[int] = 0, image_size: int = 64,
                 action_repeat: int = DEFAULT_ACTION_REPEAT,
                 episode_frames: int = DEFAULT_EPISODE_FRAMES, reward_free: bool = False,
                 obs_state: bool = False, shadowsize: int = 0, pixels: bool = True,
                 terrain: Optional[str] = None, meshes: bool = False,
                 render_mode: Optional[str] = "rgb_array"):
        spec = suite if isinstance(suite, SuiteSpec) else get_suite(suite)
        if spec.kind != "a1":
            raise ValueError(f"suite {spec.name!r} is not an A1 suite (kind {spec.kind!r})")
        spec.check_task(task)
        emb = embodiment if isinstance(embodiment, EmbodimentSpec) else spec.embodiment(embodiment)
        image_size = check_int("image_size", image_size, 1)
        action_repeat = check_int("action_repeat", action_repeat, 1)
        episode_frames = check_int("episode_frames", episode_frames, 1)
        check_frames(action_repeat, episode_frames)
        check_int("shadowsize", shadowsize, 0)
        if terrain is None:
            terrain = T.PRETRAIN_TERRAIN if reward_free else task
        if terrain not in T.TERRAINS:
            raise ValueError(f"unknown A1 terrain {terrain!r}; valid terrains: {list(T.TERRAINS)}")
        if not (pixels or obs_state):
            raise ValueError("pixels=False needs obs_state=True (an observation must remain)")
        failed = emb.params.get("failed_joint")
        failed = None if failed is None else int(failed)

        mujoco = _mujoco()
        self._mj = mujoco
        floor_z = -T.PIT_DEPTH if terrain == "leap" else 0.0
        self.spec_ = build_spec(failed, floor_z=floor_z, meshes=bool(meshes), image_size=image_size)
        if shadowsize:
            self.spec_.visual.quality.shadowsize = int(shadowsize)
        self.model = self.spec_.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._box_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"box{i}")
                         for i in range(T.MAX_BOXES)]
        self._trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        self._home_key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        self._jnt_lo = m.jnt_range[1:, 0].copy()      # joint 0 is the free joint
        self._jnt_hi = m.jnt_range[1:, 1].copy()

        self._setup(spec, emb, task, reward_free, render_mode,
                    chosen_backend() or os.environ.get("MUJOCO_GL"), action_repeat, episode_frames)
        self.terrain = terrain
        self.failed_joint = failed
        self._size = image_size
        self._pixels = bool(pixels)
        self._obs_state = bool(obs_state)
        self._rng = np.random.default_rng(seed)
        self._renderer = None
        self.layout: Optional[T.Layout] = None
        self._prev_action = np.zeros(NUM_JOINTS)

        self._build_spaces(NUM_JOINTS, image_size if self._pixels else None,
                           STATE_DIM if self._obs_state else None)
        self._set_info(failed_joint=None if failed is None else JOINT_LABELS[failed])

    # ------------------------------------------------------------------------------------------
    @property
    def trunk_id(self) -> int:
        return self._trunk

    def targets(self, action) -> np.ndarray:
        """Joint targets (12,) for a unified action at the current joint state: HOME + the scaled
        action ACTION_SCALE a clipped by the reference's torque rule (:func:`torque_clipped_targets`)."""
        a = np.clip(self.projector.to_native(np.clip(np.asarray(action, np.float64), -1, 1)), -1, 1)
        q, qd = self.data.qpos[7:], self.data.qvel[6:]
        return HOME + torque_clipped_targets(ACTION_SCALE * a, q - HOME, qd)

    def task_reward(self) -> float:
        """The task's reward in the current physics state (:func:`envs.a1_tasks.reward`)."""
        d = self.data
        return T.reward(self.task_name, vx=float(d.qvel[0]), y=float(d.qpos[1]),
                        yaw=T.yaw_of(d.xmat[self._trunk]), tau=d.actuator_force)

    def fall_reason(self) -> Optional[str]:
        return T.fell(self.layout, self.data.xpos[self._trunk], self.data.xmat[self._trunk])

    def render_frame(self) -> np.ndarray:
        """The ``track`` camera now: (H, W, 3) uint8, upright."""
        if self._renderer is None:
            self._renderer = self._mj.Renderer(self.model, self._size, self._size)
            global _EXIT_HOOK
            if not _EXIT_HOOK:
                atexit.register(_close_live)
                _EXIT_HOOK = True
            _LIVE.add(self)
        self._renderer.update_scene(self.data, camera=CAMERA)
        return self._renderer.render()

    def _observe(self) -> Dict[str, np.ndarray]:
        obs = {}
        if self._pixels:
            obs["image"] = self._keep_frame(self.render_frame().transpose(2, 0, 1))
        obs["embodiment_id"] = self._embodiment_obs()
        if self._obs_state:
            obs["state"] = proprio_state(self.model, self.data, self._prev_action, self._trunk)
        return obs

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        mj, m, d = self._mj, self.model, self.data
        self.layout = T.sample_layout(self.terrain, self._rng)
        place_boxes(m, self._box_ids, self.layout)
        mj.mj_resetDataKeyframe(m, d, self._home_key)
        d.qpos[7:] += self._rng.uniform(-INIT_NOISE, INIT_NOISE, NUM_JOINTS)
        d.qpos[7:] = np.clip(d.qpos[7:], self._jnt_lo, self._jnt_hi)
        d.ctrl[:] = HOME
        mj.mj_forward(m, d)
        self._prev_action[:] = 0.0
        self._start_episode()
        info = self._new_info()
        info["obstacles"] = [dict(o) for o in self.layout.obstacles]
        return self._observe(), info

    def step(self, action):
        a = self._checked_action(action)
        mj, m, d = self._mj, self.model, self.data
        reward, reason = 0.0, None
        for _ in range(self._action_repeat):
            d.ctrl[:] = self.targets(a)          # the torque rule reads the joint state once a step
            mj.mj_step(m, d, nstep=SUBSTEPS)
            if not self.reward_free:
                reward += self.task_reward()
            reason = self.fall_reason()
            if reason is not None:
                break
        self._prev_action = np.clip(self.projector.to_native(np.clip(a, -1, 1)), -1, 1)
        terminated = reason is not None
        truncated = self._end_step(terminated)
        info = self._new_info()
        if terminated:
            info["fall"] = reason
        return self._observe(), (0.0 if self.reward_free else float(reward)), terminated, truncated, info

    def close(self):
        r = self.__dict__.get("_renderer")
        self._renderer = None
        if r is not None:
            r.close()
