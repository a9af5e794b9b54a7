"""Replay buffer: every frame stored once as uint8, frame stacks rebuilt from indices.

Layout. The buffer is a ring of ``capacity`` *slots*. Slot ``k`` holds one RGB frame (the newest
frame of observation ``o_k``), the episode id and the step ``t`` of ``o_k`` within its episode, and,
once the next observation has arrived, the action ``a_k``, reward ``r_k`` and termination flag of
the transition ``o_k -> o_{k+1}``. An episode of ``L`` transitions occupies ``L + 1`` slots, so a
buffer of ``capacity`` slots holds ``capacity - (episodes in it)`` transitions.

The stacked observation of slot ``k`` is rebuilt from the frames of slots ``k - (S-1) .. k`` with
the step clamped at the episode start (the first frame repeated, as the environment does). A
slot is a valid transition start only if its successor is the next step of the same episode and
every frame of its stack is still in the ring (the oldest episode loses its first slots when the
ring wraps). Windows of ``T`` steps are valid only if all ``T`` transitions lie in one episode:
they never cross an episode end.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

#: The observation stacks of a window batch, each ``(B, T, C, H, W)``; gathered only when asked.
WINDOW_OBS: tuple[str, ...] = ("seq_obs", "seq_next_obs")


@dataclass
class Batch:
    """A batch of transitions, optionally with T-step windows. Tensors on one device.

    Attributes:
        obs: ``(B, C, H, W)`` uint8, stacked observations o_t.
        action: ``(B, A)`` float32, stored actions a_t.
        reward: ``(B,)`` float32, r_t.
        not_done: ``(B,)`` float32, 0 where the transition terminated the MDP, else 1.
        next_obs: ``(B, C, H, W)`` uint8, o_{t+1}.
        index: ``(B,)`` int64, buffer slot of o_t (equal slots = identical observations).
        seq_obs: ``(B, T, C, H, W)`` uint8, o_t .. o_{t+T-1} (``None`` unless sequences sampled
            with it in ``window_obs``).
        seq_next_obs: ``(B, T, C, H, W)`` uint8, o_{t+1} .. o_{t+T} (same condition).
        seq_action: ``(B, T, A)`` float32, stored a_t .. a_{t+T-1}.
        seq_reward: ``(B, T)`` float32, r_t .. r_{t+T-1}.
        seq_not_done: ``(B, T)`` float32.
        seq_index: ``(B, T)`` int64, slots of o_t .. o_{t+T-1}.
        seq_mask: ``(B, T)`` bool, True where step k of the window is a real transition of the
            same episode (all True unless partial windows were asked for).
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    not_done: torch.Tensor
    next_obs: torch.Tensor
    index: torch.Tensor
    seq_obs: torch.Tensor | None = None
    seq_next_obs: torch.Tensor | None = None
    seq_action: torch.Tensor | None = None
    seq_reward: torch.Tensor | None = None
    seq_not_done: torch.Tensor | None = None
    seq_index: torch.Tensor | None = None
    seq_mask: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> Batch:
        """Copy to ``device`` (pinned, non-blocking copies when the target is CUDA)."""
        device = torch.device(device)
        cuda = device.type == "cuda"
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                if cuda:
                    v = v.pin_memory().to(device, non_blocking=True)
                else:
                    v = v.to(device)
            out[f.name] = v
        return Batch(**out)

    @property
    def seq_len(self) -> int:
        """T of the windows (1 when no sequences were sampled)."""
        for seq in (self.seq_index, self.seq_reward, self.seq_action, self.seq_obs, self.seq_next_obs):
            if seq is not None:
                return seq.shape[1]
        return 1


class ReplayBuffer:
    """Ring buffer of uint8 frames with index-rebuilt frame stacks (see module docstring).

    Args:
        capacity: number of slots (frames). 100,000 by default (the paper's setting, docs/methods/drq.md).
        obs_shape: ``(3 * frame_stack, H, W)`` of the stacked observations.
        action_dim: size of the action vector.
        frame_stack: S, frames per observation.
        seed: seed of the sampling generator.
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        frame_stack: int = 3,
        seed: int = 0,
    ):
        c, h, w = obs_shape
        if c % frame_stack:
            raise ValueError(f"obs channels {c} are not divisible by frame_stack {frame_stack}")
        if capacity < 2:
            raise ValueError(f"capacity must be at least 2 slots, got {capacity}")
        self.capacity = int(capacity)
        self.obs_shape = (c, h, w)
        self.frame_shape = (c // frame_stack, h, w)
        self.action_dim = int(action_dim)
        self.frame_stack = int(frame_stack)
        self.frames = np.zeros((self.capacity, *self.frame_shape), dtype=np.uint8)
        self.actions = np.zeros((self.capacity, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros((self.capacity,), dtype=np.float32)
        self.not_done = np.ones((self.capacity,), dtype=np.float32)
        self.episode = np.full((self.capacity,), -1, dtype=np.int64)
        self.t = np.zeros((self.capacity,), dtype=np.int64)
        self.has_next = np.zeros((self.capacity,), dtype=bool)
        self._cursor = 0  # next slot to write
        self._last = -1  # slot of the newest observation
        self._episode_id = -1
        self._total_slots = 0  # slots ever written
        self.num_transitions_added = 0
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ writing
    def _write_frame(self, frame: np.ndarray, t: int) -> int:
        k = self._cursor
        self.frames[k] = frame
        self.episode[k] = self._episode_id
        self.t[k] = t
        self.has_next[k] = False
        self._last = k
        self._cursor = (k + 1) % self.capacity
        self._total_slots += 1
        return k

    def _newest_frame(self, obs: np.ndarray) -> np.ndarray:
        if obs.shape != self.obs_shape or obs.dtype != np.uint8:
            raise ValueError(f"observation must be uint8 {self.obs_shape}, got {obs.dtype} {obs.shape}")
        return obs[-self.frame_shape[0] :]

    def add_first(self, obs: np.ndarray) -> None:
        """Start an episode with its first stacked observation ``(C, H, W)`` uint8."""
        self._episode_id += 1
        self._write_frame(self._newest_frame(obs), 0)

    def add(self, action: np.ndarray, reward: float, next_obs: np.ndarray, terminated: bool) -> None:
        """Append the transition from the newest observation: ``a_t, r_t, o_{t+1}``."""
        if self._last < 0:
            raise RuntimeError("add() before add_first(): start each episode with add_first(obs)")
        k = self._last
        t = int(self.t[k])
        self.actions[k] = np.asarray(action, dtype=np.float32).reshape(self.action_dim)
        self.rewards[k] = float(reward)
        self.not_done[k] = 0.0 if terminated else 1.0
        self._write_frame(self._newest_frame(next_obs), t + 1)
        self.has_next[k] = True
        self.num_transitions_added += 1

    # ------------------------------------------------------------------ validity
    @property
    def num_slots(self) -> int:
        """Slots holding data."""
        return min(self._total_slots, self.capacity)

    def __len__(self) -> int:
        """Number of transitions that can currently be sampled (valid starts for T=1)."""
        return int(self._valid_starts(np.arange(self.num_slots), 1).sum())

    def _valid_starts(self, k: np.ndarray, length: int) -> np.ndarray:
        """Bool mask: slot ``k`` starts ``length`` transitions of one episode, stack complete."""
        cap = self.capacity
        ep = self.episode[k]
        t = self.t[k]
        ok = ep >= 0
        # The whole window k .. k+length must be consecutive steps of the same episode.
        end = (k + length) % cap
        ok &= (self.episode[end] == ep) & (self.t[end] == t + length)
        # The oldest frame of o_k's stack must still be in the ring.
        back = np.minimum(t, self.frame_stack - 1)
        first = (k - back) % cap
        ok &= (self.episode[first] == ep) & (self.t[first] == t - back)
        # length < capacity guarantees end != k; has_next guards the newest slot.
        ok &= self.has_next[(k + length - 1) % cap]
        return ok

    def _sample_starts(self, batch_size: int, length: int) -> np.ndarray:
        n = self.num_slots
        if n == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        if length >= self.capacity:
            raise ValueError(f"window length {length} must be below capacity {self.capacity}")
        out = np.empty(0, dtype=np.int64)
        for _ in range(100):
            k = self.rng.integers(0, n, size=2 * batch_size + 16)
            k = k[self._valid_starts(k, length)]
            out = np.concatenate([out, k])
            if out.size >= batch_size:
                return out[:batch_size]
        valid = np.flatnonzero(self._valid_starts(np.arange(n), length))
        if valid.size == 0:
            raise RuntimeError(
                f"no window of {length} transition(s) inside one episode in the buffer yet "
                f"({self.num_transitions_added} transitions added)"
            )
        return self.rng.choice(valid, size=batch_size, replace=True)

    # ------------------------------------------------------------------ reading
    def stacked(self, slots: np.ndarray) -> np.ndarray:
        """Stacked observations of ``slots`` (any shape ``X``): ``(*X, C, H, W)`` uint8."""
        slots = np.asarray(slots)
        flat = slots.reshape(-1)
        t = self.t[flat]
        s = self.frame_stack
        # Stack position j (oldest first) shows step max(t - (S-1-j), 0) of the same episode.
        offs = np.arange(s - 1, -1, -1)[None, :]  # (1, S): S-1 .. 0
        back = np.minimum(offs, t[:, None])  # steps back, clamped at the episode start
        idx = (flat[:, None] - back) % self.capacity  # (N, S)
        frames = self.frames[idx]  # (N, S, 3, H, W)
        return frames.reshape(*slots.shape, *self.obs_shape)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly from the valid ones (CPU tensors)."""
        k = self._sample_starts(batch_size, 1)
        return self._batch(k, None)

    def sample_sequences(
        self, batch_size: int, seq_len: int, partial: bool = False, window_obs: Collection[str] = WINDOW_OBS
    ) -> Batch:
        """``batch_size`` windows of ``seq_len`` transitions that never cross an episode end.

        With ``partial=False`` (default) every window lies wholly inside one episode and
        ``seq_mask`` is all True. With ``partial=True`` any valid transition may start a window;
        steps past the episode's last transition repeat the last valid step and are masked False.
        The transition fields (``obs``, ``action``...) are the windows' first steps.
        ``window_obs`` names the window observation stacks to gather (``seq_obs``,
        ``seq_next_obs``; default both): each is ``B x T`` stacked frames, the costly part of a
        window batch, so a learner gathers only the ones its objective reads.
        """
        unknown = set(window_obs) - set(WINDOW_OBS)
        if unknown:
            raise ValueError(f"window_obs may name {list(WINDOW_OBS)}, got {sorted(unknown)}")
        if seq_len < 1:
            raise ValueError(f"seq_len must be >= 1, got {seq_len}")
        k = self._sample_starts(batch_size, 1 if partial else seq_len)
        cap = self.capacity
        steps = np.arange(seq_len)[None, :]
        slots = (k[:, None] + steps) % cap  # (B, T)
        mask = np.ones(slots.shape, dtype=bool)
        if partial:
            ep = self.episode[k][:, None]
            t0 = self.t[k][:, None]
            nxt = (slots + 1) % cap
            mask = (
                (self.episode[nxt] == ep)
                & (self.t[nxt] == t0 + steps + 1)
                & (self.episode[slots] == ep)
                & self.has_next[slots]
            )
            mask = np.cumprod(mask, axis=1).astype(bool)  # a window stops at its first gap
            last = mask.sum(axis=1, keepdims=True) - 1  # >= 0: step 0 is valid
            slots = (k[:, None] + np.minimum(steps, last)) % cap
        return self._batch(k, slots, mask, window_obs)

    def sample_for(self, batch_size: int, seq_len: int, window_obs: Collection[str] = WINDOW_OBS) -> Batch:
        """What a learner with an objective needing ``seq_len``-step windows samples:
        :meth:`sample` when ``seq_len == 1``, else :meth:`sample_sequences` (full windows, with
        the ``window_obs`` stacks)."""
        if seq_len > 1:
            return self.sample_sequences(batch_size, seq_len, window_obs=window_obs)
        return self.sample(batch_size)

    def _batch(
        self,
        k: np.ndarray,
        slots: np.ndarray | None,
        mask: np.ndarray | None = None,
        window_obs: Collection[str] = WINDOW_OBS,
    ) -> Batch:
        nxt = (k + 1) % self.capacity
        b = Batch(
            obs=torch.from_numpy(self.stacked(k)),
            action=torch.from_numpy(self.actions[k]),
            reward=torch.from_numpy(self.rewards[k]),
            not_done=torch.from_numpy(self.not_done[k]),
            next_obs=torch.from_numpy(self.stacked(nxt)),
            index=torch.from_numpy(k.astype(np.int64)),
        )
        if slots is not None:
            snext = (slots + 1) % self.capacity
            if "seq_obs" in window_obs:
                b.seq_obs = torch.from_numpy(self.stacked(slots))
            if "seq_next_obs" in window_obs:
                b.seq_next_obs = torch.from_numpy(self.stacked(snext))
            b.seq_action = torch.from_numpy(self.actions[slots])
            b.seq_reward = torch.from_numpy(self.rewards[slots])
            b.seq_not_done = torch.from_numpy(self.not_done[slots])
            b.seq_index = torch.from_numpy(slots.astype(np.int64))
            b.seq_mask = torch.from_numpy(mask)
        return b

    # ------------------------------------------------------------------ persistence
    _ARRAYS = ("frames", "actions", "rewards", "not_done", "episode", "t", "has_next")

    @property
    def slots_written(self) -> int:
        """Slots ever written (observations stored); slot ``g`` of this count lives at index
        ``g % capacity``."""
        return self._total_slots

    def export_slots(self, start: int, end: int) -> dict[str, np.ndarray]:
        """The arrays of the slots written ``start <= g < end`` (at most ``capacity`` of them), in
        write order: what an incremental checkpoint stores. ``has_next`` comes as uint8."""
        if not 0 <= start <= end <= self._total_slots or end - start > self.capacity:
            raise ValueError(
                f"slots [{start}, {end}) are not among the last {self.capacity} of the "
                f"{self._total_slots} written"
            )
        idx = np.arange(start, end) % self.capacity
        d = {name: getattr(self, name)[idx] for name in self._ARRAYS}
        d["has_next"] = d["has_next"].astype(np.uint8)
        return d

    def import_slots(self, start: int, end: int, arrays: dict[str, np.ndarray], where: str = "chunk") -> None:
        """Write back what :meth:`export_slots` gave for ``[start, end)``; shapes and dtypes are
        checked (``where`` names the source in errors)."""
        n = end - start
        if n < 0 or n > self.capacity:
            raise ValueError(f"{where}: slot range [{start}, {end}) is not 0..{self.capacity} slots")
        want = {
            "frames": ((n, *self.frame_shape), np.uint8),
            "actions": ((n, self.action_dim), np.float32),
            "rewards": ((n,), np.float32),
            "not_done": ((n,), np.float32),
            "episode": ((n,), np.int64),
            "t": ((n,), np.int64),
            "has_next": ((n,), np.uint8),
        }
        for name, (shape, dtype) in want.items():
            arr = arrays.get(name)
            if arr is None:
                raise ValueError(f"{where} lacks the array {name!r}")
            if arr.shape != shape or arr.dtype != dtype:
                raise ValueError(
                    f"{where}: {name} is {arr.dtype} {arr.shape}, expected {np.dtype(dtype)} {shape}"
                )
        idx = np.arange(start, end) % self.capacity
        for name in self._ARRAYS:
            arr = arrays[name]
            getattr(self, name)[idx] = arr.astype(bool) if name == "has_next" else arr

    def counters_state(self) -> dict[str, Any]:
        """Counters, shapes and the sampling RNG (JSON-ready): the rest of the buffer's state."""
        return {
            "cursor": self._cursor,
            "last": self._last,
            "episode_id": self._episode_id,
            "slots_written": self._total_slots,
            "transitions": self.num_transitions_added,
            "capacity": self.capacity,
            "frame_stack": self.frame_stack,
            "frame_shape": list(self.frame_shape),
            "action_dim": self.action_dim,
            "rng": _rng_to_str(self.rng),
        }

    def load_counters_state(self, d: dict[str, Any]) -> None:
        """Inverse of :meth:`counters_state`; the shapes must match this buffer's."""
        mine = (self.capacity, self.frame_stack, list(self.frame_shape), self.action_dim)
        theirs = (d["capacity"], d["frame_stack"], list(d["frame_shape"]), d["action_dim"])
        if mine != theirs:
            raise ValueError(
                f"replay state has capacity, frame_stack, frame shape, action dim {theirs}; "
                f"this buffer has {mine}"
            )
        self._cursor, self._last, self._episode_id = int(d["cursor"]), int(d["last"]), int(d["episode_id"])
        self._total_slots, self.num_transitions_added = int(d["slots_written"]), int(d["transitions"])
        self.rng = _rng_from_str(d["rng"])

    def state_dict(self) -> dict[str, np.ndarray]:
        """Arrays and counters as numpy arrays (what :meth:`save` writes). Only the slots holding
        data are included (until the ring wraps, the first ``num_slots``), so a checkpoint of a
        young run is small."""
        n = self.num_slots
        d = {name: getattr(self, name)[:n] for name in self._ARRAYS}
        d["counters"] = np.array(
            [
                self._cursor,
                self._last,
                self._episode_id,
                self._total_slots,
                self.num_transitions_added,
                self.capacity,
                self.frame_stack,
            ],
            dtype=np.int64,
        )
        return d

    def save(self, path: str | os.PathLike) -> None:
        """Write the buffer (and its sampling RNG) to ``path`` atomically (temp file + rename).

        The file is a safetensors file: ``safetensors.numpy.load_file`` reads it without pickle.
        """
        from safetensors.numpy import save_file

        from sarl.files import atomic_path

        d = self.state_dict()
        d["has_next"] = d["has_next"].astype(np.uint8)
        with atomic_path(path) as tmp:
            save_file(d, str(tmp), metadata={"rng": _rng_to_str(self.rng)})

    def load(self, path: str | os.PathLike) -> None:
        """Restore what :meth:`save` wrote; shapes must match this buffer's."""
        from safetensors import safe_open

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"replay buffer file {path} does not exist")
        try:
            with safe_open(str(path), framework="numpy") as f:
                meta = f.metadata() or {}
                d = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as e:  # safetensors raises its own error types
            raise ValueError(f"replay buffer file {path} is corrupt or not a sarl buffer: {e}") from e
        counters = d.pop("counters")
        cap, fs = int(counters[5]), int(counters[6])
        if cap != self.capacity or fs != self.frame_stack or d["frames"].shape[1:] != self.frame_shape:
            raise ValueError(
                f"replay buffer {path} has capacity {cap}, frame_stack {fs}, frames "
                f"{d['frames'].shape[1:]}; this buffer has {self.capacity}, {self.frame_stack}, "
                f"{self.frame_shape}"
            )
        n = int(d["frames"].shape[0])
        for name in self._ARRAYS:
            arr = d[name]
            if arr.shape[0] != n:
                raise ValueError(f"replay buffer {path} is corrupt: {name} has {arr.shape[0]} rows, not {n}")
            getattr(self, name)[:n] = arr.astype(bool) if name == "has_next" else arr
        self.episode[n:] = -1  # slots past the saved ones hold nothing
        self.has_next[n:] = False
        (self._cursor, self._last, self._episode_id, self._total_slots, self.num_transitions_added) = (
            int(x) for x in counters[:5]
        )
        if "rng" in meta:
            self.rng = _rng_from_str(meta["rng"])


def _rng_to_str(rng: np.random.Generator) -> str:
    import json

    return json.dumps(rng.bit_generator.state)


def _rng_from_str(s: str) -> np.random.Generator:
    import json

    state = json.loads(s)
    bg = getattr(np.random, state["bit_generator"])()
    bg.state = state
    return np.random.Generator(bg)
