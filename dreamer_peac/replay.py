"""Episode replay on memory-mapped files.

Layout of the storage directory (one per run, `runs/<name>/replay/`):

    spec.json         keys, shapes, dtypes, capacity and a storage id (written once)
    index.json        committed episodes [seq, start, length], write position, counters (atomic)
    <key>.bin         one preallocated sparse file per key: `capacity` steps of that key (a ring)

Steps arrive one at a time per worker stream. Each worker's current episode lives in a small RAM
buffer and is written contiguously into the ring when its next episode starts (`is_first=True`) or on
`flush()`. An episode that does not fit before the end of the ring goes to the start; the episodes left
in the skipped tail are evicted with the others, so the oldest episodes always go first and a window
never reads unwritten data or crosses an episode boundary.

Frames live in the page cache, not in the process heap: the files can be larger than RAM (2M frames of
64x64x3 are 24.6 GB). Only the index (a few numbers per episode) is kept in Python.

Crash safety: before a commit overwrites evicted episodes, the index without them is saved; the new
episode enters the index only after its data is written and flushed. `state_dict()` is the committed
state; `load_state_dict()` goes back to it and drops everything committed after it (and any of its
own oldest episodes that later commits have overwritten, since their data is gone).
"""
from __future__ import annotations

import json
import mmap
import os
import queue
import re
import threading
import uuid
from collections import deque
from pathlib import Path
from collections.abc import Iterator
from typing import Dict, Optional, Tuple

import numpy as np

FORMAT_VERSION = 1
_KEY_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


class ReplayError(RuntimeError):
    """Replay storage that cannot be used as asked (wrong spec, not enough data, foreign state)."""


# ----------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------
def _normalize_spec(spec) -> Dict[str, Tuple[Tuple[int, ...], np.dtype]]:
    out = {}
    for name, (shape, dtype) in spec.items():
        if not _KEY_RE.match(name):
            raise ValueError(f"replay key {name!r} must match {_KEY_RE.pattern} (it names a file)")
        shape = (shape,) if isinstance(shape, int) else tuple(int(s) for s in shape)
        out[name] = (shape, np.dtype(dtype))
    if "is_first" not in out:
        out["is_first"] = ((), np.dtype(bool))
    if out["is_first"][0] != () or out["is_first"][1] != np.dtype(bool):
        raise ValueError(f"is_first must be ((), bool), got {out['is_first']}")
    return out


def _spec_json(spec) -> dict:
    return {k: {"shape": list(s), "dtype": d.str} for k, (s, d) in sorted(spec.items())}


def _atomic_write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class _EpisodeBuffer:
    """One worker's current episode in RAM: an array per key that grows by doubling (and is reused)."""

    def __init__(self, spec, limit: int):
        self.limit = limit
        self.size = 0
        self.arrays = {k: np.empty((0,) + shape, dtype) for k, (shape, dtype) in spec.items()}

    def __len__(self) -> int:
        return self.size

    def append(self, row: dict) -> None:
        if self.size == len(self.arrays["is_first"]):
            grown = min(max(64, 2 * self.size), self.limit)
            for key, old in self.arrays.items():
                new = np.empty((grown,) + old.shape[1:], old.dtype)
                new[: self.size] = old[: self.size]
                self.arrays[key] = new
        for key, value in row.items():
            self.arrays[key][self.size] = value
        self.size += 1

    def view(self) -> dict:
        return {k: a[: self.size] for k, a in self.arrays.items()}

    def clear(self) -> None:
        self.size = 0


# ----------------------------------------------------------------------------------------------
# Replay
# ----------------------------------------------------------------------------------------------
class Replay:
    """Whole episodes in a file-backed ring of `capacity` steps; uniform windows for training.

    Args:
      directory: storage folder (created if missing; reopened if it holds a replay).
      spec: name -> (shape, dtype) of every per-step key. `is_first` ((), bool) is added if absent.
      capacity: steps kept; the oldest episodes are evicted first.
      seed: seed of the sampling RNG (its state is part of `state_dict()`).
      max_buffer: a worker's RAM buffer is committed as an episode fragment when it reaches this many
        steps, so a stream that never sends `is_first` cannot exhaust memory.
      durable: msync each written range before the index names it (survives an OS crash, not only a
        process crash).
    """

    def __init__(self, directory, spec, capacity: int, seed: int = 0, max_buffer: int = 10_000,
                 durable: bool = True):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.spec = _normalize_spec(spec)
        self.capacity = int(capacity)
        if self.capacity <= 0:
            raise ValueError(f"capacity must be > 0, got {capacity}")
        self.max_buffer = max(1, min(int(max_buffer), self.capacity))
        self.durable = durable
        self._lock = threading.RLock()          # index + memmaps (commits vs. sampling)
        self._buffer_lock = threading.Lock()    # per-worker RAM buffers
        self._buffers: Dict[int, _EpisodeBuffer] = {}
        self._datasets: list = []
        self._rng = np.random.default_rng(seed)
        self._storage_id = self._open_spec()
        self._arrays = {k: self._open_array(k, shape, dtype) for k, (shape, dtype) in self.spec.items()}
        # index (in ring order: the leftmost episode is the oldest)
        self._episodes: deque = deque()          # (seq, start, length)
        self._pos = 0                            # next write position
        self._total_steps = 0                    # steps ever committed (the run's total)
        self._next_seq = 0                       # never reused within a storage
        self._stored = 0                         # steps currently stored (= len)
        self._cache_key = None
        self._cache = None
        self._load_index()

    # -- storage -------------------------------------------------------------------------------
    def _open_spec(self) -> str:
        path = self.directory / "spec.json"
        want = {"format": FORMAT_VERSION, "capacity": self.capacity, "spec": _spec_json(self.spec)}
        if path.exists():
            have = json.loads(path.read_text())
            problems = []
            if have.get("format") != FORMAT_VERSION:
                problems.append(f"format {have.get('format')} != {FORMAT_VERSION}")
            if have.get("capacity") != self.capacity:
                problems.append(f"capacity {have.get('capacity')} on disk != {self.capacity} asked")
            old, new = have.get("spec", {}), want["spec"]
            for k in sorted(set(old) | set(new)):
                if old.get(k) != new.get(k):
                    problems.append(f"key {k!r}: on disk {old.get(k)} != asked {new.get(k)}")
            if problems:
                raise ReplayError(
                    f"replay storage {self.directory} was created with a different layout: "
                    + "; ".join(problems)
                    + ". Use another directory, or delete this one to start an empty replay.")
            return have["id"]
        want["id"] = uuid.uuid4().hex
        _atomic_write_json(path, want)
        return want["id"]

    def _open_array(self, key, shape, dtype) -> np.memmap:
        path = self.directory / f"{key}.bin"
        nbytes = self.capacity * int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if not path.exists():
            with open(path, "wb") as f:
                f.truncate(nbytes)               # sparse: costs no disk until written
        elif path.stat().st_size != nbytes:
            raise ReplayError(f"{path} has {path.stat().st_size} bytes, expected {nbytes} "
                              f"({self.capacity} x {shape} {dtype}); the storage is damaged")
        if nbytes == 0:
            return np.zeros((self.capacity,) + shape, dtype)
        return np.memmap(path, dtype=dtype, mode="r+", shape=(self.capacity,) + shape)

    def _load_index(self) -> None:
        path = self.directory / "index.json"
        if not path.exists():
            self._save_index()
            return
        data = json.loads(path.read_text())
        self._set_index(data)

    def _set_index(self, data: dict) -> None:
        self._episodes = deque(tuple(int(x) for x in e) for e in data["episodes"])
        self._pos = int(data["pos"])
        self._total_steps = int(data["total_steps"])
        self._next_seq = int(data["next_seq"])
        self._stored = sum(e[2] for e in self._episodes)
        self._cache_key = None

    def _index_dict(self) -> dict:
        return {"episodes": [list(e) for e in self._episodes], "pos": self._pos,
                "total_steps": self._total_steps, "next_seq": self._next_seq}

    def _save_index(self) -> None:
        _atomic_write_json(self.directory / "index.json", self._index_dict())

    def _sync_range(self, start: int, stop: int) -> None:
        for arr in self._arrays.values():
            if not isinstance(arr, np.memmap):
                continue
            step_bytes = arr.strides[0]
            lo = (start * step_bytes) // mmap.PAGESIZE * mmap.PAGESIZE
            hi = stop * step_bytes
            if hi > lo:
                arr._mmap.flush(lo, hi - lo)     # msync of the written pages only

    # -- adding --------------------------------------------------------------------------------
    def add(self, step: Dict[str, np.ndarray], worker: int = 0) -> None:
        """Append one step of `worker`'s stream. `is_first=True` commits the worker's previous episode.

        `step` must hold every spec key except, optionally, `is_first` (default False); other keys are
        ignored. Values are copied. A stream whose first step (or first after `flush`) is not
        `is_first` is stored as an episode fragment whose first step has `is_first=False`.
        """
        is_first = bool(np.asarray(step.get("is_first", False)))
        row = {"is_first": is_first}
        for key, (shape, dtype) in self.spec.items():
            if key == "is_first":
                continue
            if key not in step:
                raise KeyError(f"replay step is missing key {key!r}; it has {sorted(step)}")
            value = step[key]
            if hasattr(value, "detach"):         # a torch tensor
                value = value.detach().cpu().numpy()
            arr = np.asarray(value)
            if arr.shape != shape:
                raise ValueError(f"replay key {key!r}: expected shape {shape}, got {arr.shape}")
            if not np.can_cast(arr.dtype, dtype, casting="same_kind"):
                raise TypeError(f"replay key {key!r}: cannot store {arr.dtype} values as {dtype}")
            row[key] = arr
        with self._buffer_lock:
            buf = self._buffers.get(worker)
            if buf is None:
                buf = self._buffers[worker] = _EpisodeBuffer(self.spec, self.max_buffer)
            if is_first and len(buf):
                self._commit(buf)
            buf.append(row)
            if len(buf) >= self.max_buffer:
                self._commit(buf)

    def flush(self, worker: Optional[int] = None) -> None:
        """Commit the buffered steps of one worker (or of all workers when `worker` is None)."""
        with self._buffer_lock:
            workers = list(self._buffers) if worker is None else [worker]
            for w in workers:
                buf = self._buffers.get(w)
                if buf is not None and len(buf):
                    self._commit(buf)

    def _commit(self, buf: "_EpisodeBuffer") -> None:
        """Write a worker's buffered steps into the ring as one episode and empty the buffer."""
        length = len(buf)
        data = buf.view()
        with self._lock:                         # 1. make room; samplers never see the region again
            start = self._pos
            evicted = False
            if start + length > self.capacity:   # does not fit before the end: go to the start
                while self._episodes and self._episodes[0][1] >= self._pos:
                    self._evict()                # the skipped tail holds the oldest episodes
                    evicted = True
                start = 0
            stop = start + length
            while self._episodes and self._episodes[0][1] < stop and \
                    self._episodes[0][1] + self._episodes[0][2] > start:
                self._evict()
                evicted = True
            self._pos = stop                     # reserved: no index entry points into [start, stop)
            if evicted:                          # never let the index on disk name overwritten data
                self._save_index()
        # 2. write (and msync) outside the lock, so sampling goes on meanwhile; commits are
        #    serialised by the buffer lock that the caller holds
        for key, arr in self._arrays.items():
            arr[start:stop] = data[key]
        if self.durable:
            self._sync_range(start, stop)
        with self._lock:                         # 3. publish
            self._episodes.append((self._next_seq, start, length))
            self._next_seq += 1
            self._total_steps += length
            self._stored += length
            self._cache_key = None
            self._save_index()
        buf.clear()

    def _evict(self) -> None:
        _, _, length = self._episodes.popleft()
        self._stored -= length
        self._cache_key = None

    # -- sampling ------------------------------------------------------------------------------
    def _windows(self, length: int):
        """(starts, counts, cumulative counts) of the episodes that hold a window of `length`."""
        if self._cache_key != length:
            eps = np.asarray(self._episodes, np.int64).reshape(-1, 3)
            ok = eps[:, 2] >= length
            starts, counts = eps[ok, 1], eps[ok, 2] - length + 1
            self._cache = (starts, counts, np.cumsum(counts))
            self._cache_key = length
        return self._cache

    def ready(self, length: int) -> bool:
        """Whether at least one committed episode has `length` steps (so `sample` can run)."""
        with self._lock:
            return bool(len(self._windows(length)[0]))

    def sample(self, batch: int, length: int) -> Dict[str, np.ndarray]:
        """`batch` windows of `length` steps, uniform over all windows inside committed episodes;
        `is_first[:, 0]` is True in every window."""
        with self._lock:
            starts, counts, cum = self._windows(length)
            if not len(starts):
                longest = max((e[2] for e in self._episodes), default=0)
                raise ReplayError(
                    f"cannot sample windows of {length} steps: no committed episode is that long "
                    f"({len(self._episodes)} episodes, {self._stored} steps, longest {longest}). "
                    f"Add more steps, or check ready(length) first.")
            r = self._rng.integers(0, cum[-1], size=batch)
            ep = np.searchsorted(cum, r, side="right")
            first = starts[ep] + r - (cum[ep] - counts[ep])
            idx = first[:, None] + np.arange(length)[None, :]
            out = {k: np.asarray(arr[idx]) for k, arr in self._arrays.items()}
        # Every window starts a sequence: the RSSM resets there and the window's first action (which led
        # into it from outside) is masked, as the official replay (CEURL dreamer_replay.py:139-140).
        out["is_first"][:, 0] = True
        return out

    def dataset(self, batch: int, length: int, device="cpu", prefetch: int = 2) -> "Prefetcher":
        """An iterator of torch batches (B, T, ...) sampled by a background thread."""
        return self.stream(lambda i: self.sample(batch, length), lambda: self.ready(length),
                           device=device, prefetch=prefetch)

    # -- n-step transitions (the DDPG backbone) ---------------------------------------------------
    def _shard_windows(self, length: int, shards: int, shard: int):
        """(starts, counts, cumulative counts) of windows in the episodes with seq % shards == shard."""
        key = ("shard", length, shards, shard)
        if self._cache_key != key:
            eps = np.asarray(self._episodes, np.int64).reshape(-1, 3)
            ok = (eps[:, 2] >= length) & (eps[:, 0] % shards == shard)
            starts, counts = eps[ok, 1], eps[ok, 2] - length + 1
            self._cache = (starts, counts, np.cumsum(counts))
            self._cache_key = key
        return self._cache

    def nstep_ready(self, nstep: int, history: int = 0, shards: int = 1) -> bool:
        """Whether every shard holds an episode long enough for one n-step transition."""
        with self._lock:
            return all(len(self._shard_windows(history + nstep + 1, shards, k)[0]) for k in range(shards))

    def sample_nstep(self, batch: int, nstep: int, discount: float, history: int = 0, obs_key: str = "state",
                     shards: int = 1, shard: int = 0, extra_keys=(), frame_stack: int = 1) -> Dict[str, np.ndarray]:
        """`batch` n-step transitions from the episodes of one shard (seq % shards == shard), uniform over
        the windows of H + n + 1 steps inside them (H = `history`). With window w = steps j .. j+H+n of
        one episode (the step arrays hold the action that LED to each obs):
            obs = w[H], action = w[H+1].action, next_obs = w[H+n],
            reward = sum_{i<n} discount^i w[H+1+i].reward (up to a terminal step),
            discount = discount^n, 0 when a terminal step lies in w[H+1 .. H+n],
            embodiment_id = w[H+1], extra keys (a skill) at w[H],
            his_obs = w[0 .. H-1] obs, his_action = w[1 .. H] action (history > 0).
        With episodes of one length this is the official sampler: a uniform episode, then a uniform
        index, obs indices H .. len-1-n (CEURL DMC_state replay_buffer.py:151-181).
        frame_stack = k > 1 (DrQ from pixels): every obs (obs, next_obs, his_obs) is the concatenation along
        channels of the frames at t-k+1 .. t, oldest first, each index clamped to the episode's first step
        (so an episode starts with its reset frame repeated k times, RL-ViGen robo_wrapper.py:62-113);
        the store keeps single frames, k times less than storing stacks."""
        k = int(frame_stack)
        if k < 1:
            raise ValueError(f"frame_stack must be >= 1, got {frame_stack}")
        L = history + nstep + 1
        H = history
        with self._lock:
            starts, counts, cum = self._shard_windows(L, shards, shard)
            if not len(starts):
                raise ReplayError(
                    f"cannot sample {nstep}-step transitions with a history of {history} from shard "
                    f"{shard} of {shards}: no committed episode of that shard has {L} steps "
                    f"({len(self._episodes)} episodes, {self._stored} steps). Check nstep_ready() first.")
            r = self._rng.integers(0, cum[-1], size=batch)
            ep = np.searchsorted(cum, r, side="right")
            first = starts[ep] + r - (cum[ep] - counts[ep])                       # (B,) window starts
            arr = self._arrays
            obs = arr[obs_key] if k == 1 else _Stacked(arr[obs_key], starts[ep], k)
            out = {"obs": np.asarray(obs[first + H]), "next_obs": np.asarray(obs[first + H + nstep]),
                   "action": np.asarray(arr["action"][first + H + 1]),
                   "embodiment_id": np.asarray(arr["embodiment_id"][first + H + 1])}
            steps = first[:, None] + H + 1 + np.arange(nstep)[None, :]            # (B,n) the n rewarded steps
            term = (np.asarray(arr["is_terminal"][steps]) if "is_terminal" in arr
                    else np.zeros(steps.shape, bool))
            alive = np.cumprod(~term, axis=1)                                      # 1 up to and at the terminal
            before = np.concatenate([np.ones((batch, 1)), alive[:, :-1]], axis=1)  # reward counts through it
            gammas = discount ** np.arange(nstep)
            if "reward" in arr:
                out["reward"] = (np.asarray(arr["reward"][steps], np.float64) * before * gammas).sum(1).astype(np.float32)
            out["discount"] = (discount ** nstep * alive[:, -1]).astype(np.float32)
            for key in extra_keys:
                out[key] = np.asarray(arr[key][first + H])
            if H:
                hist = first[:, None] + np.arange(H)[None, :]                      # (B,H)
                out["his_obs"] = np.asarray(obs[hist])
                out["his_action"] = np.asarray(arr["action"][hist + 1])
        return out

    def nstep_dataset(self, batch: int, nstep: int, discount: float, history: int = 0, obs_key: str = "state",
                      shards: int = 1, extra_keys=(), start: int = 0, device="cpu", prefetch: int = 2,
                      frame_stack: int = 1) -> "Prefetcher":
        """Batches of `sample_nstep` for updates start, start+1, ...: batch i comes from shard (start + i) %
        shards, so a resumed run goes on with the shard the stopped one would have used."""
        return self.stream(lambda i: self.sample_nstep(batch, nstep, discount, history, obs_key, shards,
                                                       (start + i) % shards, extra_keys, frame_stack),
                           lambda: self.nstep_ready(nstep, history, shards), device=device, prefetch=prefetch)

    def stream(self, sample, ready, device="cpu", prefetch: int = 2) -> "Prefetcher":
        """An iterator of torch batches: batch i is `sample(i)` (numpy arrays), drawn by a background
        thread once `ready()` holds."""
        ds = Prefetcher(sample, ready, device, prefetch)
        self._datasets.append(ds)
        return ds

    # -- state ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._stored

    @property
    def buffered_bytes(self) -> int:
        """RAM held by the workers' episode buffers (frames not yet committed)."""
        with self._buffer_lock:
            return sum(a.nbytes for b in self._buffers.values() for a in b.arrays.values())

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def total_steps(self) -> int:
        """Steps ever committed to this replay (evicted ones included)."""
        return self._total_steps

    def state_dict(self) -> dict:
        """The committed state (index and sampling RNG; no frame data).

        Steps still in the workers' RAM buffers are not in it: call `flush()` first when the
        episodes in progress (or just finished, awaiting the next `is_first`) should survive a
        resume. Batches a prefetcher sampled but nobody consumed yet are not replayed on resume.
        """
        with self._lock:
            sd = self._index_dict()
            sd.update(format=FORMAT_VERSION, storage_id=self._storage_id, capacity=self.capacity,
                      rng=self._rng.bit_generator.state)
            return sd

    def load_state_dict(self, sd: dict) -> dict:
        """Go back to the state `sd` was taken in. Returns counts of what was dropped.

        Episodes committed after `sd` are discarded (their space is reused), and so are `sd`'s
        oldest episodes that later commits overwrote. Buffered (uncommitted) steps are dropped.
        """
        if sd.get("storage_id") != self._storage_id:
            raise ReplayError(
                f"this replay state belongs to another storage (id {sd.get('storage_id')}), not to "
                f"{self.directory} (id {self._storage_id}); was the replay directory deleted or replaced?")
        if sd.get("capacity") != self.capacity:
            raise ReplayError(f"replay state has capacity {sd.get('capacity')}, storage {self.capacity}")
        with self._buffer_lock, self._lock:
            present = set(self._episodes)
            wanted = [tuple(int(x) for x in e) for e in sd["episodes"]]
            kept = [e for e in wanted if e in present]
            newer = sum(1 for e in self._episodes if e[0] >= int(sd["next_seq"]))
            next_seq = max(self._next_seq, int(sd["next_seq"]))
            self._set_index(dict(episodes=kept, pos=sd["pos"], total_steps=sd["total_steps"],
                                 next_seq=next_seq))
            self._rng.bit_generator.state = sd["rng"]
            self._buffers = {}
            self._save_index()
            return {"discarded_newer": newer, "lost_overwritten": len(wanted) - len(kept)}

    def close(self) -> None:
        for ds in self._datasets:
            ds.close()
        self._datasets = []
        with self._lock:
            for arr in self._arrays.values():
                if isinstance(arr, np.memmap):
                    arr.flush()
            self._arrays = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------------------------
# Background sampling
# ----------------------------------------------------------------------------------------------
class _Stacked:
    """obs[idx] with frame stacking: idx (B,) or (B,H) absolute step indices of rows whose episodes start at
    `episode_start` (B,) -> (..., k*C, H, W), the frames t-k+1 .. t (oldest first) clamped to the start."""

    def __init__(self, frames: np.ndarray, episode_start: np.ndarray, k: int):
        self.frames, self.start, self.k = frames, episode_start, k

    def __getitem__(self, idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx)
        start = self.start.reshape(self.start.shape + (1,) * (idx.ndim - 1))
        back = np.arange(self.k - 1, -1, -1)                                   # k-1 .. 0
        rows = np.maximum(idx[..., None] - back, start[..., None])            # (..., k)
        out = np.asarray(self.frames[rows])                                    # (..., k, C, H, W)
        return out.reshape(out.shape[:idx.ndim] + (-1,) + out.shape[idx.ndim + 2:])


class Prefetcher(Iterator):
    """Iterator of torch batches filled by a daemon thread (numpy sampling, torch.from_numpy, pinned
    memory on CUDA). The host-to-device copy is issued non-blocking on the consumer's thread so it
    runs on the stream the model uses. The thread starts on the first `next()`."""

    def __init__(self, sample, ready, device="cpu", prefetch: int = 2):
        import torch

        self._torch = torch
        self.sample, self.ready = sample, ready
        self.device = torch.device(device)
        self._pin = self.device.type == "cuda"
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def _work(self) -> None:
        torch = self._torch
        i = 0
        while not self._stop.is_set():
            try:
                arrays = self.sample(i)
                i += 1
                item = {k: torch.from_numpy(v) for k, v in arrays.items()}
                if self._pin:
                    item = {k: v.pin_memory() for k, v in item.items()}
            except BaseException as exc:  # handed to the consumer
                item = exc
            while not self._stop.is_set():
                try:
                    self._queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if isinstance(item, BaseException):
                return

    def __next__(self):
        if self._stop.is_set():
            raise StopIteration
        if self._thread is None:
            if not self.ready():
                self.sample(0)  # raises the explanatory ReplayError
            self._thread = threading.Thread(target=self._work, name="replay-prefetch", daemon=True)
            self._thread.start()
        while True:
            try:
                item = self._queue.get(timeout=1.0)
                break
            except queue.Empty:
                if not self._thread.is_alive():
                    raise ReplayError("replay prefetch thread stopped") from None
        if isinstance(item, BaseException):
            raise item
        if self.device.type != "cpu":
            item = {k: v.to(self.device, non_blocking=True) for k, v in item.items()}
        return item

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        while not self._queue.empty():
            self._queue.get_nowait()
