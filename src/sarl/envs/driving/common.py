"""What both driving backends share: reward, camera rig and stitching, episode ends and metrics
(the weather is :mod:`sarl.envs.driving.weather`'s).

Everything here is a pure function or a small value type so that it is tested without a
simulator (tests/envs/test_driving.py, tests/envs/test_carla.py). The two backends
(:mod:`sarl.envs.driving.highway`, the embedded stand-in, and :mod:`sarl.envs.driving.carla_env`,
the CARLA adapter) call these and nothing else for anything the paper specifies.

Units: metres, seconds, m/s, newton-seconds (N s) for impulses, degrees for weather angles.
One *simulator step* is ``SIM_DT`` = 0.05 s; one *agent step* is ``action_repeat`` simulator steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from sarl.config.presets import DRIVING_HORIZON

# --------------------------------------------------------------------------------------------
# The paper's constants (its Table 3 and "Task Setting"; docs/driving.md)
# --------------------------------------------------------------------------------------------

#: Simulator time step in seconds (CARLA ``fixed_delta_seconds``; the stand-in integrates with it).
SIM_DT: float = 0.05
#: Collision-impulse weight C_i (per N s).
C_IMPULSE: float = 1e-4
#: Steering weight C_s.
C_STEER: float = 1.0

#: Camera yaws in degrees relative to the car's heading, stitched left to right in this order
#: (positive yaw = to the right, as in CARLA).
CAMERA_YAWS_DEG: tuple[float, ...] = (-120.0, -60.0, 0.0, 60.0, 120.0)
#: Horizontal (and, for square images, vertical) field of view of each camera.
CAMERA_FOV_DEG: float = 60.0
#: Camera pitch in degrees (negative looks down): a little more road, a little less sky.
CAMERA_PITCH_DEG: float = -8.0
#: Camera height above the ground for the stand-in; CARLA mounts them 10 cm above the roof.
CAMERA_HEIGHT_M: float = 1.7

EndReason = Literal["crash", "off_road", "stuck", "horizon"]


# --------------------------------------------------------------------------------------------
# Actions and reward
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Control:
    """A driving command decoded from the agent's action.

    Attributes:
        steer: in [-1, 1], positive = right.
        throttle: in [0, 1].
        brake: in [0, 1] (never both throttle and brake > 0).
    """

    steer: float
    throttle: float
    brake: float


def decode_action(action: ArrayLike) -> Control:
    """Decode an agent action ``[steer, throttle_brake]`` (float ``(2,)``, values clipped to [-1, 1]).

    ``throttle_brake > 0`` is throttle, ``< 0`` is brake (one pedal axis, as in the paper's
    "standardized speed and steer"). Raises ``ValueError`` on a wrong shape or non-finite values.
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (2,):
        raise ValueError(f"driving action must have shape (2,) = [steer, throttle_brake], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"driving action must be finite, got {a.tolist()}")
    steer, pedal = np.clip(a, -1.0, 1.0)
    return Control(steer=float(steer), throttle=float(max(pedal, 0.0)), brake=float(max(-pedal, 0.0)))


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"{what} must be a finite non-zero vector, got {v.tolist()}")
    return v / n


def highway_progress(velocity: ArrayLike, highway_dir: ArrayLike, dt: float = SIM_DT) -> float:
    """Distance gained along the highway in one step: ``v . u_highway * dt`` (m).

    Args:
        velocity: ``(2,)`` or ``(3,)`` velocity in m/s (world frame).
        highway_dir: same shape; the lane/highway direction, normalised here (any non-zero length).
        dt: step length in seconds.
    """
    v = np.asarray(velocity, dtype=np.float64)
    u = np.asarray(highway_dir, dtype=np.float64)
    if v.ndim != 1 or v.shape not in ((2,), (3,)) or v.shape != u.shape:
        raise ValueError(f"velocity and highway_dir must both be (2,) or (3,), got {v.shape} and {u.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"velocity must be finite, got {v.tolist()}")
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    return float(v @ _unit(u, "highway_dir")) * dt


@dataclass(frozen=True)
class RewardTerms:
    """One simulator step's reward and its three terms (``reward = progress - impulse - steer``)."""

    progress: float
    """``v . u_highway * dt`` in metres."""
    impulse_penalty: float
    """``C_i * collision_impulse``."""
    steer_penalty: float
    """``C_s * |steer|``."""

    @property
    def reward(self) -> float:
        return self.progress - self.impulse_penalty - self.steer_penalty


def reward_terms(
    velocity: ArrayLike,
    highway_dir: ArrayLike,
    collision_impulse: float,
    steer: float,
    dt: float = SIM_DT,
    c_impulse: float = C_IMPULSE,
    c_steer: float = C_STEER,
) -> RewardTerms:
    """The paper's per-step driving reward, split into its terms (see :func:`driving_reward`)."""
    if not (math.isfinite(collision_impulse) and collision_impulse >= 0):
        raise ValueError(f"collision_impulse must be a finite magnitude >= 0 (N s), got {collision_impulse}")
    if not (math.isfinite(steer) and -1.0 - 1e-9 <= steer <= 1.0 + 1e-9):
        raise ValueError(f"steer must be in [-1, 1], got {steer}")
    return RewardTerms(
        progress=highway_progress(velocity, highway_dir, dt),
        impulse_penalty=c_impulse * float(collision_impulse),
        steer_penalty=c_steer * abs(float(steer)),
    )


def driving_reward(
    velocity: ArrayLike,
    highway_dir: ArrayLike,
    collision_impulse: float,
    steer: float,
    dt: float = SIM_DT,
    c_impulse: float = C_IMPULSE,
    c_steer: float = C_STEER,
) -> float:
    """``r = v . u_highway * dt - C_i * impulse - C_s * |steer|`` for one simulator step.

    Args:
        velocity: ``(2,)``/``(3,)`` car velocity, m/s.
        highway_dir: same shape, direction of the lane the car is on (normalised here).
        collision_impulse: magnitude of the collision impulse received during the step, N s.
        steer: the steering command in [-1, 1].
        dt: step length, s (0.05).
        c_impulse, c_steer: the paper's weights (1e-4, 1.0).
    """
    return reward_terms(velocity, highway_dir, collision_impulse, steer, dt, c_impulse, c_steer).reward


def contact_impulse(
    ego_velocity: ArrayLike, other_velocity: ArrayLike, ego_mass: float, other_mass: float | None
) -> float:
    """Impulse (N s) the ego receives in a perfectly plastic collision (the stand-in's model).

    ``J = mu * |v_ego - v_other|`` with the reduced mass ``mu = m_e m_o / (m_e + m_o)``; a static
    obstacle (``other_mass=None``, infinite mass) gives ``J = m_e |v_ego - v_other|``. highway-env
    has no contact physics, so this is what the stand-in reports in place of CARLA's
    ``CollisionEvent.normal_impulse``.
    """
    dv = np.asarray(ego_velocity, dtype=np.float64) - np.asarray(other_velocity, dtype=np.float64)
    if ego_mass <= 0 or (other_mass is not None and other_mass <= 0):
        raise ValueError(f"masses must be > 0, got {ego_mass}, {other_mass}")
    mu = ego_mass if other_mass is None else ego_mass * other_mass / (ego_mass + other_mass)
    return float(mu * np.linalg.norm(dv))


# --------------------------------------------------------------------------------------------
# Cameras: stitching (frame stacking is sarl.envs.wrappers.FrameStack, shared with DMC)
# --------------------------------------------------------------------------------------------


def stitch_views(views: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """Stitch the five camera views left to right (in :data:`CAMERA_YAWS_DEG` order).

    Args:
        views: ``(5, H, W, 3)`` uint8 array or a sequence of five ``(H, W, 3)`` uint8 images.

    Returns:
        ``(H, 5 * W, 3)`` uint8 panorama; columns ``[k*W, (k+1)*W)`` are view ``k``.
    """
    v = np.asarray(views) if not isinstance(views, np.ndarray) else views
    if v.ndim != 4 or v.shape[0] != len(CAMERA_YAWS_DEG) or v.shape[3] != 3:
        raise ValueError(f"expected {len(CAMERA_YAWS_DEG)} views of shape (H, W, 3), got {v.shape}")
    if v.dtype != np.uint8:
        raise ValueError(f"views must be uint8, got {v.dtype}")
    return tile_views(v)


def tile_views(views: np.ndarray) -> np.ndarray:
    """Layout of :func:`stitch_views` for any dtype and channel count: ``(n, H, W, C) -> (H, n*W, C)``.

    The stand-in lays its per-pixel camera rays out with this, so rays and images share one order.
    """
    n, h, w, c = views.shape
    # (n, H, W, C) -> (H, n, W, C) -> (H, nW, C): view k lands in column block k.
    return np.ascontiguousarray(views.transpose(1, 0, 2, 3).reshape(h, n * w, c))


# --------------------------------------------------------------------------------------------
# Episode ends
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeLimits:
    """When a driving episode ends (counted in simulator steps of :data:`SIM_DT`)."""

    horizon: int = DRIVING_HORIZON
    """Time limit in simulator steps (1000 = 50 s); reaching it is a *truncation*."""
    stuck_speed: float = 1.0
    """A step with speed below this (m/s) counts towards being stuck."""
    stuck_steps: int = 200
    """This many consecutive slow steps (200 = 10 s) end the episode as ``stuck`` (truncation)."""
    crash_impulse: float = 0.0
    """A step whose collision impulse (N s) exceeds this is a crash (any contact by default)."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1 simulator step, got {self.horizon}")
        if self.stuck_steps < 1:
            raise ValueError(f"stuck_steps must be >= 1, got {self.stuck_steps}")
        if self.stuck_speed < 0 or self.crash_impulse < 0:
            raise ValueError("stuck_speed and crash_impulse must be >= 0")


def update_stuck(count: int, speed: float, limits: EpisodeLimits) -> int:
    """Consecutive slow steps after this step: ``count + 1`` if ``speed < stuck_speed`` else 0."""
    return count + 1 if speed < limits.stuck_speed else 0


@dataclass(frozen=True)
class EndCheck:
    """Outcome of :func:`episode_end` for one simulator step."""

    terminated: bool
    truncated: bool
    reason: EndReason | None

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def episode_end(
    steps: int,
    collision_impulse: float,
    off_road: bool,
    stuck_count: int,
    limits: EpisodeLimits,
    crashed: bool | None = None,
) -> EndCheck:
    """Does the episode end after this simulator step?

    Args:
        steps: simulator steps done so far in the episode, this one included (1-based).
        collision_impulse: impulse received during this step, N s.
        off_road: the car's centre is off every driving lane.
        stuck_count: consecutive slow steps, this one included (:func:`update_stuck`).
        limits: the thresholds.
        crashed: overrides the impulse test when the simulator flags contacts itself
            (highway-env's ``vehicle.crashed``); ``None`` uses ``impulse > limits.crash_impulse``.

    Precedence when several hold: crash, off road (both *terminated*: the car cannot go on), then
    stuck, horizon (both *truncated*: a time cut, the state is not absorbing).
    """
    if steps < 1:
        raise ValueError(f"steps counts the step just taken and must be >= 1, got {steps}")
    is_crash = crashed if crashed is not None else collision_impulse > limits.crash_impulse
    if is_crash:
        return EndCheck(True, False, "crash")
    if off_road:
        return EndCheck(True, False, "off_road")
    if stuck_count >= limits.stuck_steps:
        return EndCheck(False, True, "stuck")
    if steps >= limits.horizon:
        return EndCheck(False, True, "horizon")
    return EndCheck(False, False, None)


# --------------------------------------------------------------------------------------------
# Per-episode metrics (paper Table 4)
# --------------------------------------------------------------------------------------------

#: The keys of ``StepResult.info["episode_metrics"]`` (the trainer writes them to eval.csv).
EPISODE_METRIC_KEYS: tuple[str, ...] = (
    "distance",
    "reached_horizon",
    "mean_abs_steer",
    "mean_brake",
    "crash_intensity",
)


class DrivingLog:
    """Per-simulator-step record of one episode: reward, progress (m), steer, brake, impulse (N s)."""

    def __init__(self) -> None:
        self.reward: list[float] = []
        self.progress: list[float] = []
        self.steer: list[float] = []
        self.brake: list[float] = []
        self.impulse: list[float] = []

    def append(self, terms: RewardTerms, control: Control, impulse: float) -> None:
        self.reward.append(terms.reward)
        self.progress.append(terms.progress)
        self.steer.append(control.steer)
        self.brake.append(control.brake)
        self.impulse.append(float(impulse))

    def __len__(self) -> int:
        return len(self.reward)


@dataclass(frozen=True)
class DrivingMetrics:
    """One episode's driving metrics (paper Table 4), see :func:`driving_metrics`."""

    episode_reward: float
    distance: float
    reached_horizon: bool
    mean_abs_steer: float
    mean_brake: float
    crash_intensity: float
    steps: int
    end_reason: EndReason | None

    def episode_metrics(self) -> dict[str, float | bool]:
        """The dict for ``info["episode_metrics"]``: exactly :data:`EPISODE_METRIC_KEYS`."""
        return {k: getattr(self, k) for k in EPISODE_METRIC_KEYS}


def driving_metrics(log: DrivingLog, end_reason: EndReason | None) -> DrivingMetrics:
    """Summarise an episode's per-step log.

    ``distance`` = sum of ``v . u * dt`` (m along the highway, backwards counts negative);
    ``reached_horizon`` = the episode ended by the time limit; ``mean_abs_steer`` and ``mean_brake``
    are fractions in [0, 1] averaged over simulator steps (the paper prints them as percentages);
    ``crash_intensity`` = sum of collision impulses (N s).
    """
    if len(log) == 0:
        raise ValueError("driving_metrics needs at least one logged step")
    return DrivingMetrics(
        episode_reward=float(np.sum(log.reward)),
        distance=float(np.sum(log.progress)),
        reached_horizon=end_reason == "horizon",
        mean_abs_steer=float(np.mean(np.abs(log.steer))),
        mean_brake=float(np.mean(log.brake)),
        crash_intensity=float(np.sum(log.impulse)),
        steps=len(log),
        end_reason=end_reason,
    )


class StepTotals:
    """What one agent step's info sums over its simulator steps (both backends): the collision
    impulse (N s) and the three reward terms (``info["collision_impulse"]``, ``info["reward_terms"]``)."""

    def __init__(self) -> None:
        self.impulse = 0.0
        self.terms = {"progress": 0.0, "impulse_penalty": 0.0, "steer_penalty": 0.0}

    def add(self, terms: RewardTerms, impulse: float) -> None:
        """Add one simulator step."""
        self.impulse += impulse
        for k in self.terms:
            self.terms[k] += getattr(terms, k)


def add_episode_metrics(info: dict, end: EndCheck, log: DrivingLog) -> dict:
    """At an episode end (``end.done``) add ``episode_metrics`` (the Table 4 metrics) and
    ``episode_reward`` to the step's ``info`` (both backends); returns ``info``."""
    if end.done:
        m = driving_metrics(log, end.reason)
        info["episode_metrics"] = m.episode_metrics()
        info["episode_reward"] = m.episode_reward
    return info
