"""What both driving backends share: reward, camera rig and stitching, episode ends, metrics,
the weather schedule, and the pieces of the CARLA adapter that need no server.

Everything here is a pure function or a small value type so that it is tested without a
simulator (tests/test_driving.py, tests/test_carla.py). The two backends
(:mod:`sarl.envs.driving.highway`, the embedded stand-in, and :mod:`sarl.envs.driving.carla_env`,
the CARLA adapter) call these and nothing else for anything the paper specifies.

Units: metres, seconds, m/s, newton-seconds (N s) for impulses, degrees for weather angles.
One *simulator step* is ``SIM_DT`` = 0.05 s; one *agent step* is ``action_repeat`` simulator steps.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from sarl.config import EnvConfig
from sarl.errors import SetupError

# --------------------------------------------------------------------------------------------
# The paper's constants (its Table 3 and "Task Setting"; docs/driving.md)
# --------------------------------------------------------------------------------------------

#: Simulator time step in seconds (CARLA ``fixed_delta_seconds``; the stand-in integrates with it).
SIM_DT: float = 0.05
#: Agent steps repeat each action this many simulator steps (paper Table 3).
DRIVING_ACTION_REPEAT: int = 4
#: Episode horizon in SIMULATOR steps (= environment frames, as the paper's "1000 environmental
#: steps" and its 400,000 training frames count them): 1000 x 0.05 s = 50 s of driving.
DRIVING_HORIZON: int = 1000
#: Collision-impulse weight C_i (per N s).
C_IMPULSE: float = 1e-4
#: Steering weight C_s.
C_STEER: float = 1.0
#: Other presets of the paper's driving runs (Table 3), for the trainer and the docs.
DRIVING_BATCH_SIZE: int = 128
DRIVING_SEED_STEPS: int = 100
DRIVING_FRAMES: int = 400_000

#: Camera yaws in degrees relative to the car's heading, stitched left to right in this order
#: (positive yaw = to the right, as in CARLA).
CAMERA_YAWS_DEG: tuple[float, ...] = (-120.0, -60.0, 0.0, 60.0, 120.0)
#: Horizontal (and, for square images, vertical) field of view of each camera.
CAMERA_FOV_DEG: float = 60.0
#: Camera pitch in degrees (negative looks down): a little more road, a little less sky.
CAMERA_PITCH_DEG: float = -8.0
#: Camera height above the ground for the stand-in; CARLA mounts them 10 cm above the roof.
CAMERA_HEIGHT_M: float = 1.7

Split = Literal["train", "unseen"]
SPLITS: tuple[str, ...] = ("train", "unseen")
EndReason = Literal["crash", "off_road", "stuck", "horizon"]


def check_split(split: str) -> str:
    """Return ``split`` if it is ``train`` or ``unseen``, else raise ``ValueError``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return split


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


# --------------------------------------------------------------------------------------------
# Weather: keyframes per split, interpolated over time
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Weather:
    """Weather and lighting, in ``carla.WeatherParameters`` units (same field names).

    The CARLA adapter sets these on the server; the stand-in turns them into image effects
    (light level and tint from the sun, cloud cover, fog distance, rain streaks, wet road).
    """

    cloudiness: float = 0.0
    """0-100."""
    precipitation: float = 0.0
    """Rain, 0-100."""
    precipitation_deposits: float = 0.0
    """Puddles, 0-100."""
    wind_intensity: float = 0.0
    """0-100."""
    sun_azimuth_angle: float = 0.0
    """Degrees, 0-360."""
    sun_altitude_angle: float = 75.0
    """Degrees, -90 (midnight) to 90 (zenith)."""
    fog_density: float = 0.0
    """0-100."""
    fog_distance: float = 0.0
    """Metres where fog starts."""
    wetness: float = 0.0
    """0-100."""


_RANGES: dict[str, tuple[float, float]] = {
    "cloudiness": (0, 100),
    "precipitation": (0, 100),
    "precipitation_deposits": (0, 100),
    "wind_intensity": (0, 100),
    "sun_azimuth_angle": (0, 360),
    "sun_altitude_angle": (-90, 90),
    "fog_density": (0, 100),
    "fog_distance": (0, 1e4),
    "wetness": (0, 100),
}

#: Training weathers: all in daylight (sun altitude >= 40 degrees).
TRAIN_WEATHERS: dict[str, Weather] = {
    "clear_noon": Weather(5, 0, 0, 10, 40, 75, 0, 0, 0),
    "cloudy_noon": Weather(70, 0, 0, 40, 120, 65, 5, 0, 0),
    "light_rain_day": Weather(65, 25, 20, 35, 200, 55, 8, 0, 40),
    "hazy_morning": Weather(25, 0, 0, 15, 90, 40, 25, 20, 0),
    "breezy_afternoon": Weather(35, 0, 0, 70, 250, 50, 0, 0, 0),
}
#: Unseen weathers: all at dawn/dusk/twilight (sun altitude <= 15 degrees) and mostly harsher,
#: so no interpolation between unseen keyframes reaches a training one (altitude separates them).
UNSEEN_WEATHERS: dict[str, Weather] = {
    "clear_sunset": Weather(10, 0, 0, 10, 270, 8, 0, 0, 0),
    "rainy_dusk": Weather(85, 70, 60, 60, 300, 3, 15, 0, 80),
    "foggy_dawn": Weather(40, 0, 0, 5, 90, 12, 60, 10, 10),
    "stormy_twilight": Weather(95, 90, 80, 90, 260, -5, 30, 0, 100),
    "overcast_evening": Weather(90, 10, 10, 25, 280, 15, 10, 0, 30),
}
#: Sun-altitude bands that keep the splits disjoint (checked by the tests).
TRAIN_SUN_ALTITUDE: tuple[float, float] = (40.0, 90.0)
UNSEEN_SUN_ALTITUDE: tuple[float, float] = (-10.0, 15.0)
#: The weather of a run without distractions (``backgrounds="none"``).
STATIC_WEATHER: Weather = TRAIN_WEATHERS["clear_noon"]


def weathers_for(split: str) -> dict[str, Weather]:
    """The keyframe set of ``split``."""
    return dict(TRAIN_WEATHERS if check_split(split) == "train" else UNSEEN_WEATHERS)


def interpolate_weather(a: Weather, b: Weather, t: float) -> Weather:
    """Blend ``a`` (t=0) to ``b`` (t=1); the sun azimuth takes the shorter way round the circle."""
    t = float(np.clip(t, 0.0, 1.0))
    out = {}
    for f in fields(Weather):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "sun_azimuth_angle":
            d = (y - x + 180.0) % 360.0 - 180.0
            out[f.name] = (x + t * d) % 360.0
        else:
            out[f.name] = x + t * (y - x)
    return Weather(**out)


def clip_weather(w: Weather) -> Weather:
    """Clamp every field to its CARLA range."""
    return replace(w, **{k: float(np.clip(getattr(w, k), *r)) for k, r in _RANGES.items()})


class WeatherSchedule:
    """Weather that changes during an episode.

    Keyframes are drawn from the split's set (consecutive ones distinct); the weather moves from
    one to the next over ``period`` simulator steps with a smoothstep, so a 1000-step episode sees
    about four changes. ``dynamic=False`` holds the first keyframe for the whole episode.
    """

    def __init__(
        self,
        split: str,
        rng: np.random.Generator,
        period: int = 250,
        dynamic: bool = True,
        keyframes: dict[str, Weather] | None = None,
    ) -> None:
        if period < 1:
            raise ValueError(f"period must be >= 1 simulator step, got {period}")
        self.split = check_split(split)
        self.keyframes = keyframes if keyframes is not None else weathers_for(split)
        if not self.keyframes:
            raise ValueError("WeatherSchedule needs at least one keyframe")
        self.names = sorted(self.keyframes)
        self.rng, self.period, self.dynamic = rng, period, dynamic
        self._seq: list[str] = []
        self.new_episode()

    def new_episode(self) -> None:
        """Draw a new keyframe sequence (call at every reset)."""
        self._seq = [self.names[int(self.rng.integers(len(self.names)))]]

    def _key(self, i: int) -> str:
        while len(self._seq) <= i:
            choices = [n for n in self.names if n != self._seq[-1]] or self.names
            self._seq.append(choices[int(self.rng.integers(len(choices)))])
        return self._seq[i]

    def at(self, step: int) -> Weather:
        """The weather at simulator step ``step`` (>= 0) of the current episode."""
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        if not self.dynamic:
            return self.keyframes[self._key(0)]
        i, r = divmod(step, self.period)
        t = r / self.period
        t = t * t * (3.0 - 2.0 * t)  # smoothstep: no jumps in the rate of change at keyframes
        return interpolate_weather(self.keyframes[self._key(i)], self.keyframes[self._key(i + 1)], t)

    def label(self, step: int) -> str:
        """``"from->to"``: the keyframes the weather moves between at ``step`` (for ``info``);
        just the keyframe's name when the schedule is static."""
        if not self.dynamic:
            return self._key(0)
        i = step // self.period
        return f"{self._key(i)}->{self._key(i + 1)}"


# --------------------------------------------------------------------------------------------
# Backend selection and the CARLA pieces that need no server
# --------------------------------------------------------------------------------------------

BACKENDS: tuple[str, ...] = ("highway", "carla")
DEFAULT_CARLA_HOST = "127.0.0.1"
DEFAULT_CARLA_PORT = 2000
#: The CARLA version the adapter is written and pinned against (pyproject ``carla`` extra).
CARLA_VERSION = "0.9.16"


def resolve_backend(environ: dict[str, str] | None = None) -> str:
    """``SARL_DRIVING_BACKEND`` (``highway`` default, or ``carla``); anything else raises."""
    env = os.environ if environ is None else environ
    b = env.get("SARL_DRIVING_BACKEND", "highway").strip().lower() or "highway"
    if b not in BACKENDS:
        raise ValueError(f"SARL_DRIVING_BACKEND must be one of {BACKENDS}, got {b!r}")
    return b


def carla_address(environ: dict[str, str] | None = None) -> tuple[str, int]:
    """``(CARLA_HOST, CARLA_PORT)`` from the environment (defaults 127.0.0.1:2000), validated."""
    env = os.environ if environ is None else environ
    host = env.get("CARLA_HOST", DEFAULT_CARLA_HOST).strip() or DEFAULT_CARLA_HOST
    raw = env.get("CARLA_PORT", str(DEFAULT_CARLA_PORT)).strip()
    try:
        port = int(raw)
    except ValueError:
        raise ValueError(f"CARLA_PORT must be an integer, got {raw!r}") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"CARLA_PORT must be in 1..65535, got {port}")
    return host, port


def resolve_driving(cfg: EnvConfig, environ: dict[str, str] | None = None) -> EnvConfig:
    """``cfg`` with its driving fields made concrete: the backend (``SARL_DRIVING_BACKEND``, else
    ``highway``), the horizon (``SARL_DRIVING_HORIZON``, else :data:`DRIVING_HORIZON`) and, for
    CARLA, the server's address and the client's timeout (``CARLA_HOST``, ``CARLA_PORT``,
    ``SARL_CARLA_TIMEOUT``, else 127.0.0.1:2000 and 10 s), where ``cfg`` leaves them ``None``.
    What a driving run's config.json records."""
    env = os.environ if environ is None else environ
    backend = cfg.driving_backend or resolve_backend(env)
    horizon = cfg.driving_horizon
    if horizon is None:
        raw = env.get("SARL_DRIVING_HORIZON", str(DRIVING_HORIZON))
        try:
            horizon = int(raw)
        except ValueError:
            msg = f"SARL_DRIVING_HORIZON must be an integer of simulator steps, got {raw!r}"
            raise ValueError(msg) from None
        if horizon < 1:
            raise ValueError(f"SARL_DRIVING_HORIZON must be >= 1, got {horizon}")
    carla: dict[str, Any] = {}
    if backend == "carla":
        host, port = carla_address(env)
        timeout = cfg.carla_timeout_s
        if timeout is None:
            raw = env.get("SARL_CARLA_TIMEOUT", "10")
            try:
                timeout = float(raw)
            except ValueError:
                raise ValueError(f"SARL_CARLA_TIMEOUT must be a number of seconds, got {raw!r}") from None
        carla = {
            "carla_host": cfg.carla_host if cfg.carla_host is not None else host,
            "carla_port": cfg.carla_port if cfg.carla_port is not None else port,
            "carla_timeout_s": timeout,
        }
    return replace(cfg, driving_backend=backend, driving_horizon=horizon, **carla)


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
        f"stand-in (env.driving_backend=highway, unset SARL_DRIVING_BACKEND){tail}"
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
