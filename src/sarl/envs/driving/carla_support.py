"""The pieces of the CARLA adapter (:mod:`sarl.envs.driving.carla_env`) that need no server, kept
apart so that they are tested without one (tests/envs/test_carla.py): version checks, the no-server
message, the camera buffer's conversion, collision bookkeeping and spawn picking.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from sarl.errors import SetupError

#: The CARLA version the adapter is written and pinned against (pyproject ``carla`` extra).
CARLA_VERSION = "0.9.16"


def parse_carla_version(v: str) -> tuple[int, int, int]:
    """``"0.9.16"`` -> ``(0, 9, 16)``; suffixes such as ``-dirty`` or ``-3-g1a2b`` are ignored."""
    m = re.match(r"\s*v?(\d+)\.(\d+)(?:\.(\d+))?", str(v))
    if not m:
        raise ValueError(f"cannot parse a CARLA version from {v!r}")
    return int(m.group(1)), int(m.group(2)), int(m.group(3) or 0)


def check_carla_versions(client_version: str, server_version: str, strict: bool = False) -> str | None:
    """Compare the client (Python ``carla`` package) and server versions.

    Returns ``None`` when they agree. A different patch release (e.g. 0.9.15 vs 0.9.16) returns a
    warning message (and issues a ``UserWarning``) unless ``strict``, which raises; a different
    major/minor release always raises ``SetupError``: the RPC protocol is not compatible.
    """
    c, s = parse_carla_version(client_version), parse_carla_version(server_version)
    if c == s:
        return None
    msg = (
        f"CARLA client {client_version} and server {server_version} differ; install the matching "
        f"client (pip install carla=={server_version.split('-')[0]}) or run a {client_version} server"
    )
    if c[:2] != s[:2] or strict:
        raise SetupError(msg)
    warnings.warn(msg, UserWarning, stacklevel=2)
    return msg


def no_server_message(host: str, port: int, timeout_s: float, detail: str = "") -> str:
    """The error text when no CARLA server answers (kept here so it is tested without carla)."""
    tail = f" (client said: {detail})" if detail else ""
    return (
        f"no CARLA server answered at {host}:{port} within {timeout_s:g}s; start one with "
        f"./CarlaUE4.sh -RenderOffScreen (CARLA {CARLA_VERSION}) on that machine, point sarl at it with "
        f"env.carla_host/env.carla_port (or CARLA_HOST/CARLA_PORT), or use the embedded highway-env "
        f"stand-in (env.backend=highway, unset SARL_DRIVING_BACKEND){tail}"
    )


def carla_image_to_rgb(raw: bytes | memoryview | np.ndarray, height: int, width: int) -> np.ndarray:
    """A CARLA ``sensor.camera.rgb`` buffer (BGRA, 8 bit, row-major) -> ``(H, W, 3)`` uint8 RGB."""
    buf = np.frombuffer(raw, dtype=np.uint8) if not isinstance(raw, np.ndarray) else raw.reshape(-1)
    if buf.size != height * width * 4:
        raise ValueError(f"camera buffer has {buf.size} bytes, expected {height}x{width}x4 BGRA")
    return np.ascontiguousarray(buf.reshape(height, width, 4)[:, :, 2::-1])


class CollisionAccumulator:
    """Collision impulses keyed by simulator frame (filled from the sensor's callback thread).

    ``add`` sums the magnitudes of the events of a frame; ``pop_until(frame)`` returns (and
    forgets) the total of every frame up to and including ``frame``, so events that arrive a tick
    late still count, once.
    """

    def __init__(self) -> None:
        import threading

        self._lock = threading.Lock()
        self._by_frame: dict[int, float] = {}

    def add(self, frame: int, impulse: Sequence[float]) -> None:
        mag = float(np.linalg.norm(np.asarray(impulse, dtype=np.float64)))
        with self._lock:
            self._by_frame[frame] = self._by_frame.get(frame, 0.0) + mag

    def pop_until(self, frame: int) -> float:
        with self._lock:
            done = [f for f in self._by_frame if f <= frame]
            return float(sum(self._by_frame.pop(f) for f in done))

    def clear(self) -> None:
        with self._lock:
            self._by_frame.clear()


def pick_npc_spawns(
    ego_xy: ArrayLike,
    spawn_xy: ArrayLike,
    n: int,
    rng: np.random.Generator,
    min_dist: float = 15.0,
    max_dist: float = 400.0,
) -> list[int]:
    """Indices of up to ``n`` spawn points for traffic around the ego.

    Points closer than ``min_dist`` (m) to the ego are skipped (they would overlap it); the rest are
    taken at random among those within ``max_dist``, so the 10 cars share the ego's stretch of a
    highway that is several km long. Falls back to the nearest points if too few are in range.
    """
    e = np.asarray(ego_xy, dtype=np.float64).reshape(2)
    p = np.asarray(spawn_xy, dtype=np.float64).reshape(-1, 2)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    d = np.linalg.norm(p - e, axis=1)
    ok = np.flatnonzero(d >= min_dist)
    near = ok[d[ok] <= max_dist]
    if len(near) >= n:
        return sorted(int(i) for i in rng.choice(near, size=n, replace=False))
    rest = ok[np.argsort(d[ok])]
    return sorted(int(i) for i in rest[:n])
