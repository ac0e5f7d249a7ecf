"""Several embodiment envs stepped in parallel worker processes.

Each worker (``spawn``: a fresh interpreter, so each has its own GL context) builds its env from a
picklable factory (``functools.partial(envs.make_env, ...)`` or any closure: factories go through
cloudpickle). Frames are written by the worker straight into one shared-memory array (N, 3, H, W) uint8
(a DMC env renders into its slot directly through ``env.image_out``); only the small keys (ids, state
vectors), rewards and infos travel through the pipes.

No auto-reset: a worker whose episode ended stays ended until the caller resets it with
``reset_one(i, seed)`` or ``reset(seeds, mask)``.

``copy=True`` (default, as gymnasium's AsyncVectorEnv) returns a fresh image batch each call;
``copy=False`` returns the shared array itself, valid until the next ``step``/``reset`` call.

``step_async(actions)`` / ``step_wait()`` split a step in two, so that the caller can compute (e.g. a
learner update) while the workers step and render. With ``copy=False`` the shared array is being
written while a step is in flight.
"""
from __future__ import annotations

import multiprocessing as mp
import traceback
from multiprocessing import shared_memory
from typing import Callable, Dict, List, Optional, Sequence

import cloudpickle
import numpy as np


def _worker(index: int, conn, fn_bytes: bytes) -> None:
    shm = None
    env = None
    try:
        try:
            env = cloudpickle.loads(fn_bytes)()
            conn.send(("ok", (env.observation_space, env.action_space)))
        except BaseException:  # noqa: BLE001 (reported to the parent)
            conn.send(("error", traceback.format_exc()))
            return
        slot = None
        while True:
            cmd, arg = conn.recv()
            try:
                if cmd == "shm" and arg is None:
                    conn.send(("ok", None))
                elif cmd == "shm":
                    name, shape = arg
                    shm = shared_memory.SharedMemory(name=name)
                    slot = np.ndarray(shape, np.uint8, buffer=shm.buf)[index]
                    inner = getattr(env, "unwrapped", env)
                    if hasattr(inner, "image_out"):
                        inner.image_out = slot      # the env renders straight into shared memory
                    conn.send(("ok", None))
                elif cmd == "reset":
                    obs, info = env.reset(seed=arg)
                    conn.send(("ok", (_put_image(obs, slot), info)))
                elif cmd == "step":
                    obs, rew, term, trunc, info = env.step(arg)
                    conn.send(("ok", (_put_image(obs, slot), rew, term, trunc, info)))
                elif cmd == "close":
                    conn.send(("ok", None))
                    break
                else:
                    raise ValueError(f"unknown command {cmd!r}")
            except BaseException:  # noqa: BLE001
                conn.send(("error", traceback.format_exc()))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        slot = None
        if env is not None:
            try:
                env.close()
            except Exception:  # noqa: BLE001
                pass
        if shm is not None:
            try:
                inner = getattr(env, "unwrapped", env)
                if hasattr(inner, "image_out"):
                    inner.image_out = None
                shm.close()
            except Exception:  # noqa: BLE001 (views may still exist at shutdown)
                pass


def _put_image(obs: Dict[str, np.ndarray], slot: Optional[np.ndarray]) -> Dict[str, np.ndarray]:
    rest = dict(obs)
    if slot is None:            # an env without images (state observations only)
        return rest
    img = rest.pop("image")
    if img is not slot:
        np.copyto(slot, img)
    return rest


class VectorEnvError(RuntimeError):
    """A worker failed; the message carries the worker's index and traceback."""


class VectorEnv:
    def __init__(self, env_fns: Sequence[Callable[[], object]], copy: bool = True,
                 start_method: str = "spawn"):
        if len(env_fns) == 0:
            raise ValueError("VectorEnv needs at least one env factory")
        # Choose the backend here so that every worker inherits MUJOCO_GL and never probes.
        from envs.rendering import ensure_backend
        ensure_backend()
        self.num_envs = len(env_fns)
        self.copy = bool(copy)
        self._closed = False
        self._pending = False     # a step_async() whose results step_wait() has not collected
        self._shm = None
        ctx = mp.get_context(start_method)
        self._conns, self._procs = [], []
        for i, fn in enumerate(env_fns):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(i, child, cloudpickle.dumps(fn)), daemon=True,
                            name=f"envs.vector.worker{i}")
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)
        try:
            ready = self._recv_all(range(self.num_envs))
            self.observation_space, self.action_space = ready[0]
            has_image = "image" in getattr(self.observation_space, "spaces", {})
            shape = tuple(self.observation_space["image"].shape) if has_image else None
            for i, (osp, asp) in enumerate(ready):
                ishape = tuple(osp["image"].shape) if has_image and "image" in osp.spaces else None
                if ishape != shape or asp.shape != self.action_space.shape:
                    raise ValueError(f"worker {i}'s env has image {ishape} / action {asp.shape}, "
                                     f"worker 0's has {shape} / {self.action_space.shape}; all "
                                     f"must match")
            self._images = None
            if has_image:
                full = (self.num_envs,) + shape
                self._shm = shared_memory.SharedMemory(create=True, size=int(np.prod(full)))
                self._images = np.ndarray(full, np.uint8, buffer=self._shm.buf)
                self._images[...] = 0
            for c in self._conns:
                c.send(("shm", (self._shm.name, full) if has_image else None))
            self._recv_all(range(self.num_envs))
        except BaseException:
            self.close()
            raise
        self._rest: List[Optional[Dict[str, np.ndarray]]] = [None] * self.num_envs

    # ------------------------------------------------------------------------------------------
    def _recv_all(self, indices) -> list:
        results, errors = [], []
        for i in indices:
            try:
                status, payload = self._conns[i].recv()
            except (EOFError, ConnectionResetError, BrokenPipeError):
                status, payload = "error", f"worker {i} died (exit code {self._procs[i].exitcode})"
            if status == "error":
                errors.append(f"[worker {i}]\n{payload}")
                results.append(None)
            else:
                results.append(payload)
        if errors:
            raise VectorEnvError("env worker(s) failed:\n" + "\n".join(errors))
        return results

    def _check_idle(self, name: str) -> None:
        if self._pending:
            raise RuntimeError(f"{name}() while a step_async() is in flight: call step_wait() first")

    def _batch(self) -> Dict[str, np.ndarray]:
        out = {}
        if self._images is not None:
            out["image"] = self._images.copy() if self.copy else self._images
        if self._rest[0] is not None and all(r is not None for r in self._rest):
            for k in self._rest[0]:
                out[k] = np.stack([r[k] for r in self._rest])
        return out

    def reset(self, seeds: Optional[Sequence[Optional[int]]] = None,
              mask: Optional[Sequence[bool]] = None):
        """Resets the workers in ``mask`` (default all). Returns (obs batch, infos); workers not in
        the mask keep their last observation and get an empty info."""
        self._check_idle("reset")
        seeds = [None] * self.num_envs if seeds is None else list(seeds)
        if len(seeds) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
        mask = [True] * self.num_envs if mask is None else [bool(m) for m in mask]
        if len(mask) != self.num_envs:
            raise ValueError(f"expected a mask of {self.num_envs}, got {len(mask)}")
        idx = [i for i in range(self.num_envs) if mask[i]]
        for i in idx:
            self._conns[i].send(("reset", None if seeds[i] is None else int(seeds[i])))
        infos: List[dict] = [{} for _ in range(self.num_envs)]
        for i, (rest, info) in zip(idx, self._recv_all(idx)):
            self._rest[i], infos[i] = rest, info
        return self._batch(), infos

    def reset_one(self, i: int, seed: Optional[int] = None):
        """Resets worker ``i``. Returns that env's (obs, info), obs with its own image copy."""
        if not 0 <= i < self.num_envs:
            raise ValueError(f"worker index {i} out of range 0..{self.num_envs - 1}")
        self._check_idle("reset_one")
        self._conns[i].send(("reset", None if seed is None else int(seed)))
        rest, info = self._recv_all([i])[0]
        self._rest[i] = rest
        obs = {} if self._images is None else {"image": self._images[i].copy()}
        obs.update(rest)
        return obs, info

    def step(self, actions):
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions) -> None:
        """Sends one step to every worker and returns at once: the workers step (and render) while
        the caller computes. ``step_wait()`` collects the results; nothing else may be called between."""
        self._check_idle("step_async")
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"expected actions of shape ({self.num_envs}, A), got {actions.shape}")
        for i, c in enumerate(self._conns):
            c.send(("step", actions[i]))
        self._pending = True

    def step_wait(self):
        """-> (obs batch, rewards, terminated, truncated, infos) of the step sent by ``step_async``."""
        if not self._pending:
            raise RuntimeError("step_wait() without a step_async() in flight")
        self._pending = False
        results = self._recv_all(range(self.num_envs))
        rewards = np.empty(self.num_envs, np.float64)
        term = np.empty(self.num_envs, bool)
        trunc = np.empty(self.num_envs, bool)
        infos = []
        for i, (rest, r, te, tr, info) in enumerate(results):
            self._rest[i] = rest
            rewards[i], term[i], trunc[i] = r, te, tr
            infos.append(info)
        return self._batch(), rewards, term, trunc, infos

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._pending:            # collect the step in flight so that the close replies line up
            self._pending = False
            for c, p in zip(self._conns, self._procs):
                try:
                    if p.is_alive() and c.poll(10):
                        c.recv()
                except (EOFError, OSError):
                    pass
        for c, p in zip(self._conns, self._procs):
            try:
                if p.is_alive():
                    c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for c, p in zip(self._conns, self._procs):
            try:
                if p.is_alive() and c.poll(10):
                    c.recv()
            except (EOFError, OSError):
                pass
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
            c.close()
        if self._shm is not None:
            self._images = None
            try:
                self._shm.close()
            except BufferError:
                pass
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass
            self._shm = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
