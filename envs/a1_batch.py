"""A1-disabled as the paper ran it: N envs stepped at once, from states, on the reference's barrier tracks.

``A1BatchEnv(suite, task, num_envs)`` steps N Unitree A1s (each its own embodiment of the suite, one
failed joint each) in MuJoCo's C code across threads (``mujoco.rollout`` over a pool of ``MjData``, one
per thread, and one ``MjModel`` per env: each env has its own failed joint, domain randomisation and
terrain window), with the policy in the loop at 50 Hz::

    env = A1BatchEnv("a1_disabled", "climb", num_envs=4096, seed=0)
    obs = env.reset()                                   # (N, 48) float32
    obs, reward, done, info = env.step(actions)         # actions (N, 12); reward, done (N,)

Everything per step outside the physics is vectorised numpy over the N envs: the joint targets (the
reference's torque-limited target clip, :func:`envs.a1.torque_clipped_targets`), the observation, the
reward terms, the terminations, the curriculum and the resets. Each env resets on its own when it ends
(``done``: terminated or timed out, ``info["time_out"]`` tells which); the observation returned for it
is its first of the next episode (``info["terminal_obs"]`` holds the last one of the ended episode).
The only Python loops over envs are over the envs whose height-field window moves (a reset or the
robot walking 0.45 m from the window's centre) and, once, the building of the models.

Robot and tasks are those of the gymnasium env (one builder, :func:`envs.a1.build_spec` with
``scene="track"``; tasks in :mod:`envs.a1_tasks`): Robot Parkour Learning's A1 (github:ZiwenZhuang/
parkour at 96317ac) and its five barrier tracks (run = a1_field, climb = a1_jump, leap, crawl, tilt).
The terrain of a task is the reference's grid of levels x tracks (:func:`envs.a1_tasks.build_terrain`,
absolute heights in numpy); each env's model holds a height-field *window* of it (``WINDOW`` samples
square, 2 m) centred near the robot and moved with it, and two crawl-bar boxes that collide with
nothing (the reference's virtual crawl bar; its penetration is a point-in-box test on the track's table).

Observation (``obs="proprio"``, default; float32, clipped to +-100, the reference's order and scales):
base linear velocity in the base frame x 2 (3), base angular velocity x 0.25 (3), gravity in the base
frame (3), the command vx, vy, yaw rate x (2, 2, 0.25) (3), q - q0 (12), qdot x 0.05 (12), the last
action (12) = 48. Joints are in the model's order FR, FL, RR, RL x (hip, thigh, calf). ``obs="oracle"``
adds the reference's simulator-only parts (81 in all): base_pose (6: xyz x 0, roll, pitch, yaw),
robot_config (17: friction, trunk CoM xyz, trunk mass, 12 motor strengths), engaging_block (8: distance
to the next obstacle along x, its one-hot kind of 5, its 2 parameters), sidewall_distance (2).

Reward (``reward="reference"``, default): the task's terms x scale x dt, total clipped at >= 0 (96317ac's
only_positive_rewards), :func:`envs.a1_tasks.reference_terms`; ``reward="shaped"``: the gymnasium env's
reward (:func:`envs.a1_tasks.shaped_reward`, y from the track's centre line); ``reward_free=True``:
0 (pre-training; the terms are still computed for the curriculum and the logs), on the run task's
track unless ``terrain`` says otherwise.

Resume: :meth:`state_dict` / :meth:`load_state_dict` hold the physics state, the RNG, the curriculum
levels, commands, counters and episode sums: an env built with the same arguments and loaded from a
state dict makes the same next steps as the one it came from.
"""
from __future__ import annotations

import copy
import os
import time
from typing import Dict, Optional, Sequence

import numpy as np

from envs import a1 as A
from envs import a1_tasks as T
from envs.registry import SuiteSpec, get_suite

ACTION_CLIP = 100.0               # normalization.clip_actions
OBS_CLIP = 100.0                  # normalization.clip_observations
WINDOW = 81                       # height samples per side of a window (2 m at 0.025 m)
RECENTRE = 0.45                   # m from the window's centre that moves the window
HFIELD_TOP = 2.0                  # m of height range inside one window
OBS_PARTS = {"proprioception": 48, "base_pose": 6, "robot_config": 17, "engaging_block": 8,
             "sidewall_distance": 2}
OBS_SETS = {"proprio": ("proprioception",), "oracle": tuple(OBS_PARTS)}
FRICTION_RANGE, FRICTION_BUCKETS = (0.0, 2.0), 64
ADDED_MASS = (1.0, 3.0)
COM_X, COM_Y = (-0.05, 0.15), (-0.1, 0.1)
MOTOR_STRENGTH = (0.9, 1.1)
INIT_X, INIT_Y = (0.2, 0.6), (-0.25, 0.25)
INIT_VEL = (-0.5, 0.5)
INIT_DOF_RATIO = (0.5, 1.5)
INIT_DOF_VEL = (-3.0, 3.0)
CONTACT_FORCE = 1.0               # N on the trunk that ends an episode
COMMAND_SCALE = np.array([2.0, 2.0, 0.25])


class A1BatchEnv:
    """N A1-disabled envs stepped at once (module doc).

    Args: ``suite`` an A1 suite name; ``task`` one of run, climb, leap, crawl, tilt; ``num_envs`` N;
    ``seed`` (terrain, domain randomisation, resets, commands); ``embodiments`` the embodiment ids the
    envs cycle through (default the suite's training ones); ``obs`` "proprio" | "oracle"; ``reward``
    "reference" | "shaped"; ``reward_free``; ``terrain`` the task whose track to use (default the task's,
    the run track when reward-free); ``levels`` / ``tracks`` the grid (default 20 x 50, the reference's);
    ``episode_steps`` (1000: 20 s); ``domain_rand`` (friction, added mass, CoM, motor strength);
    ``random_start`` (the first episodes start at a random step, as the reference's runner does);
    ``volume`` "coarse" | "reference" (the penetration points, :func:`envs.a1_tasks.volume_points`);
    ``virtual`` the crawl bar's (default the task's: virtual); ``nthread`` the physics threads (default
    the CPU count)."""

    def __init__(self, suite="a1_disabled", task: str = "run", num_envs: int = 256, seed: int = 0, *,
                 embodiments: Optional[Sequence[int]] = None, obs: str = "proprio",
                 reward: str = "reference", reward_free: bool = False, terrain: Optional[str] = None,
                 levels: int = T.NUM_LEVELS, tracks: int = T.NUM_TRACKS, episode_steps: int = 1000,
                 domain_rand: bool = True, random_start: bool = True, volume: str = "coarse",
                 virtual: Optional[bool] = None, nthread: Optional[int] = None):
        spec = suite if isinstance(suite, SuiteSpec) else get_suite(suite)
        if spec.kind != "a1":
            raise ValueError(f"suite {spec.name!r} is not an A1 suite (kind {spec.kind!r})")
        spec.check_task(task)
        if obs not in OBS_SETS:
            raise ValueError(f"obs must be one of {list(OBS_SETS)}, got {obs!r}")
        if reward not in ("reference", "shaped"):
            raise ValueError(f"reward must be 'reference' or 'shaped', got {reward!r}")
        terrain = terrain or (T.PRETRAIN_TRACK if reward_free else task)
        if terrain not in T.TRACK_TASKS:
            raise ValueError(f"unknown A1 track {terrain!r}; valid tracks: {list(T.TRACK_TASKS)}")
        for name, v, lo in (("num_envs", num_envs, 1), ("levels", levels, 1), ("tracks", tracks, 1),
                            ("episode_steps", episode_steps, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
        ids = list(spec.train_ids if embodiments is None else embodiments)
        if not ids:
            raise ValueError("embodiments is empty")
        for e in ids:
            spec.embodiment(e)                       # raises on an unknown id
        mujoco = A._mujoco()
        from mujoco import rollout
        self._mj = mujoco
        self.suite, self.task_name, self.track_name = spec, task, terrain
        self.task = T.TRACK_TASKS[terrain]
        if virtual is not None and bool(virtual) != self.task.virtual:
            from dataclasses import replace
            self.task = replace(self.task, virtual=bool(virtual))
        self.num_envs, self.seed = int(num_envs), int(seed)
        self.obs_parts, self.reward_kind, self.reward_free = OBS_SETS[obs], reward, bool(reward_free)
        self.obs_dim = sum(OBS_PARTS[p] for p in self.obs_parts)
        self.action_dim = A.NUM_JOINTS
        self.episode_steps, self.random_start = int(episode_steps), bool(random_start)
        self.dt = A.CONTROL_DT
        self.domain_rand = bool(domain_rand)
        n = self.num_envs

        # ---- terrain and per-env constants (drawn from the seed, in this order) ------------------
        rng = np.random.default_rng(self.seed)
        terrain_seed, dr_seed, self._run_seed = rng.integers(0, 2 ** 63, 3)
        self.terrain = T.build_terrain(self.task, np.random.default_rng(terrain_seed), levels, tracks)
        self.embodiment_ids = np.array([ids[i % len(ids)] for i in range(n)], np.int64)
        self.failed_joint = np.array([spec.embodiment(e).params["failed_joint"]
                                      for e in self.embodiment_ids], np.int64)
        self.working = np.ones((n, A.NUM_JOINTS))
        self.working[np.arange(n), self.failed_joint] = 0.0
        dr = np.random.default_rng(dr_seed)
        if self.domain_rand:
            buckets = dr.uniform(*FRICTION_RANGE, FRICTION_BUCKETS)
            self.friction = buckets[dr.integers(0, FRICTION_BUCKETS, n)]
            self.added_mass = dr.uniform(*ADDED_MASS, n)
            self.com_offset = np.stack([dr.uniform(*COM_X, n), dr.uniform(*COM_Y, n),
                                        dr.uniform(*self.task.com_z, n)], axis=1)
            self.motor_strength = dr.uniform(*MOTOR_STRENGTH, (n, A.NUM_JOINTS))
        else:
            self.friction = np.ones(n)
            self.added_mass = np.zeros(n)
            self.com_offset = np.zeros((n, 3))
            self.motor_strength = np.ones((n, A.NUM_JOINTS))
        # the terrain column of each env (terrain_types): envs spread evenly over the tracks
        self.cols = np.floor(np.arange(n) / (n / self.terrain.cols)).astype(np.int64)

        # ---- models: one per env ---------------------------------------------------------------
        bases = {}
        for j in sorted(set(self.failed_joint.tolist())):
            bases[j] = A.build_spec(j, scene="track", hfield_samples=WINDOW, hfield_scale=T.HSCALE,
                                    hfield_top=HFIELD_TOP).compile()
            # a geom compiled at its body's origin is placed by the body's frame alone (sameframe):
            # the window is moved through geom_pos, which must then be read
            hf = mujoco.mj_name2id(bases[j], mujoco.mjtObj.mjOBJ_GEOM, "terrain")
            bases[j].geom_sameframe[hf] = 0
        base = bases[self.failed_joint[0]]
        self._hfield_geom = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
        self._bar_geoms = [mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_GEOM, f"bar{i}")
                           for i in range(A.NUM_CRAWL_BARS)]
        self._trunk = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        robot_geoms = [g for g in range(base.ngeom) if base.geom_bodyid[g] >= self._trunk]
        scratch = mujoco.MjData(base)
        self.trunk_mass = base.body_mass[self._trunk] + self.added_mass
        self.trunk_com = base.body_ipos[self._trunk] + self.com_offset
        self.models = []
        for i in range(n):
            m = copy.copy(bases[self.failed_joint[i]])
            # PhysX averages the two frictions (robot U[0, 2], terrain 1.0); MuJoCo takes the larger
            # of the two geoms': the terrain gets 0 and the robot the average
            m.geom_friction[self._hfield_geom, 0] = 0.0
            m.geom_friction[robot_geoms, 0] = (self.friction[i] + 1.0) / 2
            m.body_mass[self._trunk] = self.trunk_mass[i]
            m.body_ipos[self._trunk] = self.trunk_com[i]
            mujoco.mj_setConst(m, scratch)
            self.models.append(m)
        self.nthread = int(nthread or os.cpu_count() or 1)
        self._datas = [mujoco.MjData(base) for _ in range(self.nthread)]
        self._pool = rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        self._nstate = mujoco.mj_stateSize(base, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._nsens = base.nsensordata
        self._touch = base.sensor_adr[mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_SENSOR,
                                                        A.TOUCH_SENSOR)]
        # state layout (mjSTATE_FULLPHYSICS): time, qpos (19), qvel (18), ...
        self._qp = slice(1, 1 + base.nq)
        self._qv = slice(1 + base.nq, 1 + base.nq + base.nv)
        self.fk = A.LegKinematics(base)
        self.soft_limits = T.soft_dof_limits(base.jnt_range[1:, 0], base.jnt_range[1:, 1],
                                             self.task.soft_dof_pos_limit)
        vp = T.volume_points(volume)
        self._points = vp
        self.volume = volume
        self._state0 = np.zeros(self._nstate)
        mujoco.mj_getState(base, scratch, self._state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._need_points = self.task.obstacle is not None or "engaging_block" in self.obs_parts

        # ---- buffers ---------------------------------------------------------------------------
        self.state = np.tile(self._state0, (n, 1))
        self._out_state = np.empty((n, A.SUBSTEPS, self._nstate))
        self._out_sens = np.empty((n, A.SUBSTEPS, self._nsens))
        self._control = np.empty((n, A.SUBSTEPS, A.NUM_JOINTS))
        self.window = np.zeros((n, 2), np.int64)          # the window's first sample (i0, j0)
        self.rng = np.random.default_rng(self._run_seed)
        self.levels = np.zeros(n, np.int64)
        self.origins = np.zeros((n, 3))
        self.commands = np.zeros((n, 3))
        self.episode_length = np.zeros(n, np.int64)
        self.last_actions = np.zeros((n, A.NUM_JOINTS))
        self.episode_sums: Dict[str, np.ndarray] = {k: np.zeros(n) for k in self.task.scales}
        self.episode_return = np.zeros(n)
        self.total_steps = 0
        self.episodes = 0
        self.physics_seconds = 0.0                        # wall time inside mujoco.rollout
        self._init_done = False
        self._ready = False

    # ------------------------------------------------------------------------------------------
    # Terrain windows
    # ------------------------------------------------------------------------------------------
    def _place_window(self, i: int, x: float, y: float) -> None:
        """Centres env i's height-field window (and its crawl bars) on world (x, y)."""
        ter, m = self.terrain, self.models[i]
        half = (WINDOW - 1) // 2
        i0, j0 = int(round(x / T.HSCALE)) - half, int(round(y / T.HSCALE)) - half
        self.window[i] = (i0, j0)
        h = ter.window(i0, j0, WINDOW)
        zmin = float(h.min())
        m.hfield_data[:] = np.clip((h.T - zmin) / HFIELD_TOP, 0.0, 1.0).ravel()   # rows along y
        m.geom_pos[self._hfield_geom] = ((i0 + half) * T.HSCALE, (j0 + half) * T.HSCALE, zmin)
        if self.task.obstacle != "crawl":
            return
        r, c = T.track_index(ter, np.array([x, y]))
        bars = ter.bars[r:r + 2, c].reshape(-1, 4)
        bars = bars[~np.isnan(bars[:, 0])]
        bars = bars[np.argsort(np.abs((bars[:, 0] + bars[:, 1]) / 2 - x))][:len(self._bar_geoms)]
        ymid = ter.origins[r, c, 1]
        for k, g in enumerate(self._bar_geoms):
            if k < len(bars):
                x0, x1, z0, z1 = bars[k]
                half_size = np.array([(x1 - x0) / 2, ter.track_width[r, c] / 2, (z1 - z0) / 2])
                m.geom_pos[g] = ((x0 + x1) / 2, ymid, (z0 + z1) / 2)
            else:
                half_size = np.full(3, 0.01)
                m.geom_pos[g] = (x, y, A.PARK_Z)
            m.geom_size[g] = half_size
            m.geom_rbound[g] = float(np.linalg.norm(half_size))
            m.geom_aabb[g] = np.concatenate([np.zeros(3), half_size])
            if not self.task.virtual:
                m.geom_contype[g], m.geom_conaffinity[g] = 0, 1

    def _recentre(self, ids: np.ndarray, pos: np.ndarray) -> None:
        """Windows of envs ``ids`` centred on ``pos`` (len(ids), >= 2) (a loop over these envs only)."""
        for i, p in zip(ids, pos):
            self._place_window(int(i), float(p[0]), float(p[1]))

    def _window_centres(self) -> np.ndarray:
        return (self.window + (WINDOW - 1) // 2) * T.HSCALE

    # ------------------------------------------------------------------------------------------
    # Resets
    # ------------------------------------------------------------------------------------------
    def _resample_commands(self, ids: np.ndarray) -> None:
        if len(ids) == 0:
            return
        k = len(ids)
        cmd = np.zeros((k, 3))
        cmd[:, 0] = self.rng.uniform(*self.task.command_x, k)
        cmd[:, :2] *= (np.linalg.norm(cmd[:, :2], axis=1) > T.MIN_COMMAND)[:, None]
        self.commands[ids] = cmd

    def _reset_envs(self, ids: np.ndarray) -> None:
        """New episodes for envs ``ids`` (reset_idx): curriculum already applied to self.levels."""
        if len(ids) == 0:
            return
        k, rng, task, ter = len(ids), self.rng, self.task, self.terrain
        self.origins[ids] = ter.origins[self.levels[ids], self.cols[ids]]
        st = np.tile(self._state0, (k, 1))
        qpos = np.zeros((k, 19))
        qpos[:, :3] = self.origins[ids]
        qpos[:, 0] += rng.uniform(*INIT_X, k)
        qpos[:, 1] += rng.uniform(*INIT_Y, k)
        qpos[:, 2] += task.init_z
        if task.init_rot is not None:
            roll, pitch = rng.uniform(*task.init_rot, k), rng.uniform(*task.init_rot, k)
            cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2)
            qpos[:, 3:7] = np.stack([cr * cp, sr * cp, cr * sp, -sr * sp], axis=1)
        else:
            qpos[:, 3] = 1.0
        qpos[:, 7:] = A.HOME * rng.uniform(*INIT_DOF_RATIO, (k, A.NUM_JOINTS))
        qvel = np.zeros((k, 18))
        vel = rng.uniform(*INIT_VEL, (k, 6))
        rot = A.LegKinematics.quat_to_mat(qpos[:, 3:7])
        qvel[:, :3] = vel[:, :3]                                    # world frame
        qvel[:, 3:6] = np.einsum("nji,nj->ni", rot, vel[:, 3:])   # world -> base frame
        qvel[:, 6:] = rng.uniform(*INIT_DOF_VEL, (k, A.NUM_JOINTS))
        st[:, self._qp], st[:, self._qv] = qpos, qvel
        self.state[ids] = st
        self._resample_commands(ids)
        self.last_actions[ids] = 0.0
        self.episode_length[ids] = 0
        for v in self.episode_sums.values():
            v[ids] = 0.0
        self.episode_return[ids] = 0.0
        self._recentre(ids, qpos)

    def reset(self) -> np.ndarray:
        """Starts every env anew (levels: the reference's initial ones) and returns obs (N, D)."""
        n, task = self.num_envs, self.task
        top = min(task.max_init_level, self.terrain.rows - 1) if task.curriculum else self.terrain.rows - 1
        self.levels = self.rng.integers(0, top + 1, n)
        ids = np.arange(n)
        self._reset_envs(ids)
        if self.random_start:
            self.episode_length = self.rng.integers(0, self.episode_steps, n)
        self._init_done = False
        self._ready = True
        return self._observe(self._base_quantities(self.state), self.last_actions)

    # ------------------------------------------------------------------------------------------
    # Step
    # ------------------------------------------------------------------------------------------
    def _base_quantities(self, state: np.ndarray) -> Dict[str, np.ndarray]:
        qpos, qvel = state[:, self._qp], state[:, self._qv]
        rot = A.LegKinematics.quat_to_mat(qpos[:, 3:7])
        return {"qpos": qpos, "qvel": qvel, "rot": rot, "pos": qpos[:, :3],
                "v_world": qvel[:, :3], "v_body": np.einsum("nji,nj->ni", rot, qvel[:, :3]),
                "w_body": qvel[:, 3:6], "gravity": -rot[:, 2, :]}   # R^T (0, 0, -1)

    def world_points(self, qpos: np.ndarray):
        """(points (N, P, 3) in the world, weights (P,)) of the robots' volume points."""
        (p, r), (pt, rt), (pc, rc) = self.fk.frames(qpos)
        vb, wb = self._points["base"]
        vt, wt = self._points["thigh"]
        vc, wc = self._points["calf"]
        pts = [p[:, None] + np.einsum("nij,pj->npi", r, vb),
               (pt[:, :, None] + np.einsum("nlij,pj->nlpi", rt, vt)).reshape(len(qpos), -1, 3),
               (pc[:, :, None] + np.einsum("nlij,pj->nlpi", rc, vc)).reshape(len(qpos), -1, 3)]
        weights = np.concatenate([np.full(len(vb), wb), np.full(4 * len(vt), wt),
                                  np.full(4 * len(vc), wc)])
        return np.concatenate(pts, axis=1), weights

    def _observe(self, b: Dict[str, np.ndarray], actions: np.ndarray,
                 points: Optional[np.ndarray] = None) -> np.ndarray:
        parts = []
        for name in self.obs_parts:
            if name == "proprioception":
                parts += [b["v_body"] * 2.0, b["w_body"] * 0.25, b["gravity"],
                          self.commands * COMMAND_SCALE, b["qpos"][:, 7:] - A.HOME,
                          b["qvel"][:, 6:] * 0.05, actions]
            elif name == "base_pose":
                parts += [np.zeros((self.num_envs, 3)), T.euler_xyz(b["qpos"][:, 3:7])]
            elif name == "robot_config":
                parts += [self.friction[:, None], self.trunk_com, self.trunk_mass[:, None],
                          self.motor_strength]
            elif name == "engaging_block":
                if points is None:
                    points, _ = self.world_points(b["qpos"])
                min_dx = np.min(points[:, :, 0] - b["pos"][:, None, 0], axis=1)
                parts.append(T.engaging_block(self.terrain, b["pos"], min_dx))
            elif name == "sidewall_distance":
                parts.append(T.sidewall_distance(self.terrain, b["pos"]))
        return np.clip(np.concatenate(parts, axis=1), -OBS_CLIP, OBS_CLIP).astype(np.float32)

    def step(self, actions):
        """Steps every env one 50 Hz control step; returns obs (N, D) float32, reward (N,) float32,
        done (N,) bool and info (module doc)."""
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, np.float64)
        if a.shape != (self.num_envs, self.action_dim):
            raise ValueError(f"actions must have shape {(self.num_envs, self.action_dim)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions has non-finite values")
        a = np.clip(a, -ACTION_CLIP, ACTION_CLIP)
        prev = self.state
        q0, qd0 = prev[:, self._qp][:, 7:], prev[:, self._qv][:, 6:]
        targets = A.HOME + A.torque_clipped_targets(A.ACTION_SCALE * a, q0 - A.HOME, qd0,
                                                    self.motor_strength)
        self._control[:] = targets[:, None, :]
        t0 = time.perf_counter()
        self._pool.rollout(self.models, self._datas, prev, self._control, nstep=A.SUBSTEPS,
                           state=self._out_state, sensordata=self._out_sens, skip_checks=True)
        self.physics_seconds += time.perf_counter() - t0
        out = self._out_state
        new = out[:, -1].copy()
        # a rollout that hit a MuJoCo warning stops advancing: such an env ends its episode
        unstable = ~np.isclose(out[:, -1, 0] - prev[:, 0], A.CONTROL_DT) | ~np.all(np.isfinite(new), 1)
        new[unstable] = prev[unstable]
        self.state = new
        # torques of the 4 physics steps, from the state each started in; joint states after each
        qs = np.concatenate([prev[:, None, self._qp], out[:, :-1, self._qp]], axis=1)[..., 7:]
        qds = np.concatenate([prev[:, None, self._qv], out[:, :-1, self._qv]], axis=1)[..., 6:]
        tau = A.pd_torques(targets[:, None, :], qs, qds, self.working[:, None, :])
        b = self._base_quantities(new)

        # windows follow the robots
        far = np.flatnonzero(np.any(np.abs(b["pos"][:, :2] - self._window_centres()) > RECENTRE, axis=1))
        self._recentre(far, b["pos"][far])

        self.episode_length += 1
        self.total_steps += 1
        resample = np.flatnonzero(self.episode_length % int(T.COMMAND_SECONDS / self.dt) == 0)
        self._resample_commands(resample)

        # volume points (penetration, the obstacle the robot is in)
        n, task, ter = self.num_envs, self.task, self.terrain
        pen_d = pen_v = None
        stepping = np.zeros(n, np.int64)
        points = None
        if self._need_points:
            points, w = self.world_points(b["qpos"])
            if task.obstacle is not None:
                before, _ = self.world_points(prev[:, self._qp])
                speed = np.linalg.norm(points - before, axis=-1) / self.dt + 1e-3
                pen_d = T.penetration(ter, points) * speed * w
                pen_v = T.penetration(ter, points, mask_only=True) * speed * w
                stepping = T.stepping_obstacle(ter, points)

        # terminations and rewards
        rpy = T.euler_xyz(b["qpos"][:, 3:7])
        contact = self._out_sens[:, -1, self._touch] > CONTACT_FORCE
        reasons = T.terminations(task, ter, rpy, b["pos"], self.origins[:, 2], stepping, contact)
        reasons["unstable"] = unstable
        terminated = np.logical_or.reduce(list(reasons.values()))
        time_out = (self.episode_length >= self.episode_steps) & ~terminated
        terms = T.reference_terms(self.commands, b["w_body"], b["v_world"], tau,
                               out[:, :, self._qv][..., 6:], out[:, :, self._qp][..., 7:],
                               self.soft_limits, A.TORQUE_LIMIT, pen_d, pen_v)
        total, scaled = T.total_reward(task, terms, self.dt)
        for k, v in scaled.items():
            self.episode_sums[k] += v
        if self.reward_free:
            reward = np.zeros(n)
        elif self.reward_kind == "shaped":
            y = b["pos"][:, 1] - ter.origins[self.levels, self.cols, 1]
            reward = T.shaped_reward(self.task_name, b["v_world"][:, 0], y, rpy[:, 2], tau[:, -1])
        else:
            reward = total
        self.episode_return += reward
        done = terminated | time_out
        ids = np.flatnonzero(done)
        info = {"time_out": time_out, "terminated": terminated, "reward_terms": scaled,
                "terminal_obs": self._observe(b, a, points)}
        if len(ids):
            info["episode"] = {"env_ids": ids, "return": self.episode_return[ids].copy(),
                               "length": self.episode_length[ids].copy(),
                               "level": self.levels[ids].copy(),
                               "x": b["pos"][ids, 0] - self.origins[ids, 0],
                               "reasons": {k: v[ids].copy() for k, v in reasons.items()},
                               "sums": {k: v[ids].copy() for k, v in self.episode_sums.items()}}
            if task.curriculum and self._init_done:
                furthest = None
                if task.virtual:
                    pts = points if points is not None else self.world_points(b["qpos"])[0]
                    furthest = pts[ids, :, 0].max(axis=1)
                up, down = T.curriculum_moves(
                    task, ter, b["pos"][ids, :2], self.origins[ids, :2], self.commands[ids],
                    self.levels[ids], self.cols[ids], furthest,
                    {k: self.episode_sums[k][ids] for k in self.episode_sums}, self.dt)
                self.levels[ids] = T.next_levels(self.levels[ids], up, down, self.rng, ter.rows)
            self.episodes += len(ids)
            self._reset_envs(ids)
            b = self._base_quantities(self.state)
            points = None
        self._init_done = True
        self.last_actions = a
        obs = self._observe(b, a, points)
        return obs, reward.astype(np.float32), done, info

    # ------------------------------------------------------------------------------------------
    # Exact resume
    # ------------------------------------------------------------------------------------------
    _STATE_KEYS = ("state", "window", "levels", "origins", "commands", "episode_length",
                   "last_actions", "episode_return", "total_steps", "episodes", "_init_done", "_ready")

    def state_dict(self) -> dict:
        """Everything the next steps depend on beyond the constructor's arguments (module doc)."""
        out = {k: copy.deepcopy(getattr(self, k)) for k in self._STATE_KEYS}
        out["episode_sums"] = {k: v.copy() for k, v in self.episode_sums.items()}
        out["rng"] = copy.deepcopy(self.rng.bit_generator.state)
        out["config"] = {"task": self.track_name, "num_envs": self.num_envs, "seed": self.seed,
                         "embodiment_ids": self.embodiment_ids.copy()}
        return out

    def load_state_dict(self, sd: dict) -> None:
        cfg = sd["config"]
        if (cfg["task"], cfg["num_envs"], cfg["seed"]) != (self.track_name, self.num_envs, self.seed) \
                or not np.array_equal(cfg["embodiment_ids"], self.embodiment_ids):
            raise ValueError(f"state dict of another batched env ({cfg['task']}, {cfg['num_envs']} envs, "
                             f"seed {cfg['seed']}); this one: ({self.track_name}, {self.num_envs} envs, "
                             f"seed {self.seed})")
        for k in self._STATE_KEYS:
            v = sd[k]
            setattr(self, k, v.copy() if isinstance(v, np.ndarray) else v)
        self.episode_sums = {k: v.copy() for k, v in sd["episode_sums"].items()}
        self.rng.bit_generator.state = copy.deepcopy(sd["rng"])
        half = (WINDOW - 1) // 2
        centres = (self.window + half) * T.HSCALE
        self._recentre(np.arange(self.num_envs), centres)

    def close(self) -> None:
        pool = self.__dict__.get("_pool")
        if pool is not None:
            pool.close()
            self._pool = None
