"""The embedded driving task: a STAND-IN for the paper's CARLA experiment, built on highway-env.

Its numbers are NOT CARLA's. It exists so that the driving pipeline (five stitched 60-degree
cameras, the paper's reward, episode ends and metrics, distractions that differ between training
and evaluation) runs in tests and on laptops without a multi-GB simulator server. Every step's
``info["backend"]`` says ``"highway-standin"``; results from it must be reported as such.

What it is
    * The road: a ring highway (two 200 m straights joined by half circles of 60 m inner radius,
      3 lanes of 4 m, 780-830 m a lap) built from highway-env's lanes inside highway-env's
      ``racetrack-oval-v0`` environment class (:class:`RacetrackEnvOval`, with ContinuousAction's
      kinematic bicycle car). Why not the stock oval: its 15-20 m radius bends need |steer| ~ 0.3-0.4
      to follow, and with the paper's ``1.0 * |steer|`` penalty (against ~0.5-1 m of progress per
      step) the reward would punish staying on the road. Town04's highway bends are wide; so are
      these (|steer| ~ 0.1). Why not ``highway-v0``: it is straight, so ``v . u_highway`` is just
      ``v_x`` and "full throttle, wheel straight" nearly solves it; a ring needs steering.
    * Traffic: 10 highway-env IDM/MOBIL cars (12-18 m/s, lanes limited to 20 m/s); the ego starts
      at rest on the first straight, like a CARLA spawn.
    * The ego's pedals: ``throttle`` accelerates up to 4 m/s^2 (fading to 0 at 25 m/s), ``brake``
      decelerates up to 8 m/s^2 and stops the car without reversing it, coasting loses 0.15 m/s^2.
      Steering maps [-1, 1] to highway-env's default wheel angle range of +-45 degrees.
    * Collisions: highway-env only flags ``crashed``; the impulse is derived as that of a perfectly
      plastic collision, ``J = m_e m_o / (m_e + m_o) * |v_e - v_o|`` with 1500 kg cars (a static
      obstacle: ``m_e |v_e|``), at the step the contact begins (:func:`~.common.contact_impulse`).
    * Off road: the car's centre leaves every lane (highway-env ``on_road``); the drawn gravel
      shoulder beyond the edge line is already off road.

The cameras
    highway-env has no RGB observation. The stand-in keeps a top-down raster of the whole track
    (asphalt, lane markings, shoulders; drawn once with pygame at 5 px/m, with mip levels) and
    casts, for every pixel of five pinhole cameras (60 degree fov, yaw -120/-60/0/60/120, 8 degrees
    down, 1.7 m up) a ray onto the ground plane. The rays are a lookup table in the car's frame
    computed once; per step they are rotated/translated by the car's pose and gathered from the
    raster with numpy (no per-pixel Python). Other cars are 5 x 2 x 1.5 m boxes hit by the same
    rays (slab test, only on the columns that can see them). Above the horizon: sky, clouds and a
    skyline.

Distractions (``split``)
    * Scenery, the natural-looking "video" around the road: procedural ground textures with a
      skyline, animated by wind gusts rippling over the ground and cloud shadows drifting across
      everything. Training: ``meadow``, ``farmland`` (``steppe`` as a third); unseen:
      ``autumn_forest``, ``desert``, ``snowfield``. Training alternates scenery episode by episode.
    * Weather/lighting that evolves during the episode (:class:`~.common.WeatherSchedule`, the same
      schedule the CARLA adapter sends to the server): light level and tint from the sun altitude,
      sun glare, cloud cover, fog distance, rain streaks, wet darker road. Training weathers are
      daylight, unseen ones dawn/dusk/storm (disjoint by sun altitude).
"""

from __future__ import annotations

import functools
import math
import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

# SDL must pick its video driver before pygame (imported by highway_env) initialises; "dummy"
# would give black frames, "offscreen" works headless (SPEC §6).
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402
from highway_env import utils as he_utils  # noqa: E402
from highway_env.envs.common.action import ContinuousAction  # noqa: E402
from highway_env.envs.racetrack_env import RacetrackEnvOval  # noqa: E402
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane  # noqa: E402
from highway_env.road.road import Road, RoadNetwork  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402
from highway_env.vehicle.objects import Obstacle  # noqa: E402

from ..base import StepResult  # noqa: E402
from .common import (  # noqa: E402
    CAMERA_FOV_DEG,
    CAMERA_HEIGHT_M,
    CAMERA_PITCH_DEG,
    CAMERA_YAWS_DEG,
    DRIVING_ACTION_REPEAT,
    SIM_DT,
    STATIC_WEATHER,
    Control,
    DrivingLog,
    EpisodeLimits,
    FrameStack,
    Weather,
    WeatherSchedule,
    check_split,
    contact_impulse,
    decode_action,
    episode_end,
    finish_step,
    reward_terms,
    tile_views,
    update_stuck,
)

#: ``info["backend"]`` of every step: results from this task are not CARLA results.
BACKEND_NAME = "highway-standin"

# --- the ego's longitudinal model (highway-env's Vehicle integrates a commanded acceleration) ---
THROTTLE_ACCEL = 4.0
"""m/s^2 at full throttle from rest."""
BRAKE_DECEL = 8.0
"""m/s^2 at full brake."""
COAST_DECEL = 0.15
"""m/s^2 lost with no pedal (rolling resistance and drag)."""
V_MAX = 25.0
"""m/s where the engine's push has faded to zero (Town04's highway limit is 90 km/h)."""
MAX_STEER_RAD = ContinuousAction.STEERING_RANGE[1]
"""Wheel angle at steer = 1 (highway-env's default range, 45 degrees)."""
VEHICLE_MASS = 1500.0
"""kg, every car (for the derived collision impulse)."""
VEHICLE_HEIGHT = 1.5
"""m, height of the boxes the cameras see."""


def pedal_acceleration(control: Control, speed: float, dt: float = SIM_DT) -> float:
    """The ego's acceleration (m/s^2) for one step: throttle up to ``V_MAX``, brakes that stop it.

    Never lets the speed go below 0 within ``dt`` (brakes do not reverse the car).
    """
    a = THROTTLE_ACCEL * control.throttle * max(0.0, 1.0 - speed / V_MAX) - BRAKE_DECEL * control.brake
    if speed > 0:
        a -= COAST_DECEL
    return max(a, -max(speed, 0.0) / dt)


# --------------------------------------------------------------------------------------------
# The road
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RingHighway:
    """Geometry of the stand-in's ring highway (driven anticlockwise on screen: left bends)."""

    straight: float = 200.0
    """Length of each straight, m."""
    radius: float = 60.0
    """Radius of the innermost lane's centre line in the bends, m."""
    lanes: int = 3
    """Lanes in the driving direction."""
    lane_width: float = 4.0
    """m."""
    speed_limit: float = 20.0
    """m/s, what the IDM traffic keeps to."""

    def network(self) -> RoadNetwork:
        """The highway-env road network: segments a->b (straight), b->c (bend), c->d, d->a."""
        net = RoadNetwork()
        L, R, w = self.straight, self.radius, self.lane_width
        for i in range(self.lanes):
            left = LineType.CONTINUOUS if i == 0 else LineType.NONE
            right = LineType.CONTINUOUS if i == self.lanes - 1 else LineType.STRIPED
            kw: dict[str, Any] = {"line_types": (left, right), "width": w, "speed_limit": self.speed_limit}
            y = i * w  # positive lateral = outwards (to the right of the driving direction)
            net.add_lane("a", "b", StraightLane([0.0, y], [L, y], **kw))
            net.add_lane("b", "c", CircularLane([L, -R], R + y, np.pi / 2, -np.pi / 2, clockwise=False, **kw))
            net.add_lane("c", "d", StraightLane([L, -2 * R - y], [0.0, -2 * R - y], **kw))
            net.add_lane(
                "d", "a", CircularLane([0.0, -R], R + y, -np.pi / 2, -3 * np.pi / 2, clockwise=False, **kw)
            )
        return net

    @property
    def lap_length(self) -> float:
        """Length of the innermost lane's lap, m."""
        return 2 * self.straight + 2 * np.pi * self.radius


class _RingSim(RacetrackEnvOval):
    """racetrack-oval-v0's environment class with the ring above and our own traffic placement."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                # The agent never sees highway-env's observation; Kinematics of 1 car is the cheapest.
                "observation": {"type": "Kinematics", "vehicles_count": 1},
                "action": {"type": "ContinuousAction"},
                "simulation_frequency": int(round(1 / SIM_DT)),
                "policy_frequency": int(round(1 / SIM_DT)),
                "other_vehicles": 10,
                "ring": RingHighway(),
                # Searching neighbours across segment joints costs +50% simulation time; on this
                # 4-segment ring 4 x 1000-step episodes showed no traffic crash without it.
                "neighbour_vehicles_connected_lanes": False,
            }
        )
        return config

    def _make_road(self) -> None:
        self.road = Road(
            network=self.config["ring"].network(),
            np_random=self.np_random,
            record_history=False,
            neighbour_vehicles_connected_lanes=False,
        )

    def _make_vehicles(self) -> None:
        rng, ring = self.np_random, self.config["ring"]
        lane = ("a", "b", int(rng.integers(ring.lanes)))
        ego = self.action_type.vehicle_class.make_on_lane(
            self.road, lane, longitudinal=float(rng.uniform(10.0, 0.6 * ring.straight)), speed=0.0
        )
        self.controlled_vehicles = [ego]
        self.road.vehicles = [ego]
        segments = [("a", "b"), ("b", "c"), ("c", "d"), ("d", "a")]
        for _ in range(200):  # rejection sampling; the ring has room for far more than 10 cars
            if len(self.road.vehicles) > self.config["other_vehicles"]:
                break
            seg = segments[int(rng.integers(len(segments)))]
            index = (*seg, int(rng.integers(ring.lanes)))
            length = self.road.network.get_lane(index).length
            car = IDMVehicle.make_on_lane(
                self.road, index, longitudinal=float(rng.uniform(0, length)), speed=float(rng.uniform(12, 18))
            )
            # 40 m from the ego (a car arriving at 18 m/s can stop behind it), 20 m between others.
            if np.linalg.norm(car.position - ego.position) < 40.0:
                continue
            if any(np.linalg.norm(car.position - v.position) < 20.0 for v in self.road.vehicles[1:]):
                continue
            car.randomize_behavior()
            self.road.vehicles.append(car)


# --------------------------------------------------------------------------------------------
# Procedural textures (scenery and sky)
# --------------------------------------------------------------------------------------------


def _upsample_wrap(grid: np.ndarray, n: int) -> np.ndarray:
    """Smooth periodic upsampling of a ``(c,)`` or ``(c, c)`` grid to ``n`` samples per axis."""
    c = grid.shape[0]
    u = (np.arange(n) + 0.5) * c / n - 0.5
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    f = f * f * (3 - 2 * f)
    i0 %= c
    i1 = (i0 + 1) % c
    g = grid[i0] * (1 - f).reshape(-1, *([1] * (grid.ndim - 1))) + grid[i1] * f.reshape(
        -1, *([1] * (grid.ndim - 1))
    )
    if grid.ndim == 2:
        g = g[:, i0] * (1 - f)[None, :] + g[:, i1] * f[None, :]
    return g


def _noise(rng: np.random.Generator, n: int, cells: int, octaves: int = 4, dims: int = 2) -> np.ndarray:
    """Tileable value noise in [0, 1], ``(n, n)`` (dims=2) or ``(n,)`` (dims=1), float32."""
    out = np.zeros((n,) * dims)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        c = cells * 2**o
        if c > n:
            break
        out += amp * _upsample_wrap(rng.random((c,) * dims), n)
        total += amp
        amp *= 0.5
    out /= total
    lo, hi = out.min(), out.max()
    return ((out - lo) / max(hi - lo, 1e-9)).astype(np.float32)


def _gradient(x: np.ndarray, colors: list[tuple[int, int, int]]) -> np.ndarray:
    """Map ``x`` in [0, 1] through evenly spaced colour stops -> ``x.shape + (3,)`` float32."""
    stops = np.linspace(0, 1, len(colors))
    cols = np.asarray(colors, dtype=np.float32)
    return np.stack([np.interp(x, stops, cols[:, k]) for k in range(3)], axis=-1).astype(np.float32)


def _mips(tex: np.ndarray, levels: int) -> list[np.ndarray]:
    """Box-filtered mip chain of a ``(n, n, 3)`` texture (n divisible by 2**(levels-1))."""
    out = [tex]
    for _ in range(levels - 1):
        t = out[-1]
        h, w = t.shape[0] // 2, t.shape[1] // 2
        out.append(t[: 2 * h, : 2 * w].reshape(h, 2, w, 2, *t.shape[2:]).mean(axis=(1, 3)))
    return out


TEX_SIZE = 256
"""Scenery ground texture side, px (level 0)."""
TEX_PX_PER_M = 4.0
"""Scenery texture resolution at level 0 (one tile = 64 m)."""
MIP_LEVELS = 5


@dataclass
class Scenery:
    """One scenery: ground texture mips (float32 RGB 0-255), skyline (degrees over 1440 azimuth
    bins of world azimuth) and its colour, and how strongly wind gusts ripple the ground."""

    name: str
    ground: list[np.ndarray]
    skyline: np.ndarray
    skyline_color: np.ndarray
    gust: float

    def __post_init__(self) -> None:
        self.ground_side = [t.shape[0] for t in self.ground]
        self.ground_flat = [np.ascontiguousarray(t.reshape(-1, 3), dtype=np.float32) for t in self.ground]


def _ground_meadow(rng: np.random.Generator, n: int) -> np.ndarray:
    base = _gradient(_noise(rng, n, 4, 5), [(40, 82, 32), (72, 118, 44), (108, 148, 58)])
    base *= (0.82 + 0.36 * _noise(rng, n, 64, 2))[..., None]
    flowers = _noise(rng, n, 128, 1) > 0.92
    base[flowers] = (0.5 * base[flowers] + 0.5 * np.array([230, 214, 110])).astype(np.float32)
    return base


def _ground_farmland(rng: np.random.Generator, n: int) -> np.ndarray:
    cells = 4  # 16 m fields
    ids = rng.integers(0, 4, (cells, cells))
    idx = np.arange(n) * cells // n
    field = ids[idx[:, None], idx[None, :]]
    palette = np.array([(196, 172, 92), (92, 138, 50), (128, 96, 60), (166, 174, 72)], dtype=np.float32)
    col = palette[field]
    yy, xx = np.mgrid[0:n, 0:n]
    rows = np.where(field % 2 == 0, np.sin(xx * 2 * np.pi / 6), np.sin(yy * 2 * np.pi / 6))
    col *= (0.9 + 0.08 * rows + 0.2 * (_noise(rng, n, 32, 3) - 0.5))[..., None]
    return col


def _ground_steppe(rng: np.random.Generator, n: int) -> np.ndarray:
    col = _gradient(_noise(rng, n, 8, 5), [(92, 94, 52), (136, 126, 76), (160, 142, 90)])
    bush = _noise(rng, n, 32, 2) > 0.78
    col[bush] = np.array([58, 70, 40], dtype=np.float32)
    return col * (0.9 + 0.2 * _noise(rng, n, 128, 1))[..., None]


def _ground_autumn(rng: np.random.Generator, n: int) -> np.ndarray:
    n1 = _noise(rng, n, 16, 3)
    col = _gradient(n1, [(92, 56, 30), (150, 44, 28), (200, 96, 34), (224, 166, 60), (120, 70, 32)])
    gaps = _noise(rng, n, 32, 2) < 0.2
    col[gaps] *= 0.45
    return col * (0.85 + 0.3 * _noise(rng, n, 128, 1))[..., None]


def _ground_desert(rng: np.random.Generator, n: int) -> np.ndarray:
    n1 = _noise(rng, n, 4, 4)
    xx = np.arange(n, dtype=np.float32)[None, :]  # dune ripples across x, bent by the noise
    ripples = 0.5 + 0.5 * np.sin(2 * np.pi * (xx / 9.0 + 5.0 * n1))
    col = _gradient(n1, [(188, 148, 98), (214, 184, 136), (226, 200, 150)])
    return col * (0.9 + 0.12 * ripples)[..., None]


def _ground_snow(rng: np.random.Generator, n: int) -> np.ndarray:
    col = _gradient(_noise(rng, n, 8, 5), [(196, 206, 226), (226, 232, 244), (246, 248, 252)])
    rocks = _noise(rng, n, 32, 3) > 0.82
    col[rocks] = np.array([86, 86, 92], dtype=np.float32)
    return col


def _ground_plain(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.full((n, n, 3), (78, 118, 58), dtype=np.float32)


def _sky_rolling(rng, n, base, amp, cells, octaves=3, power=1.0):
    return base + amp * _noise(rng, n, cells, octaves, dims=1) ** power


_SCENERY_SPECS: dict[str, tuple[Callable[..., np.ndarray], Callable[..., np.ndarray], tuple, float]] = {
    # name: (ground texture, skyline elevation (deg) over azimuth, skyline colour, gust strength)
    "meadow": (_ground_meadow, lambda r, n: _sky_rolling(r, n, 0.3, 2.2, 6), (96, 128, 104), 1.0),
    "farmland": (_ground_farmland, lambda r, n: _sky_rolling(r, n, 0.6, 1.0, 96, 2), (46, 72, 44), 0.8),
    "steppe": (_ground_steppe, lambda r, n: _sky_rolling(r, n, 0.2, 1.6, 4), (128, 136, 150), 1.0),
    "autumn_forest": (_ground_autumn, lambda r, n: _sky_rolling(r, n, 1.2, 1.8, 64, 2), (110, 60, 36), 0.7),
    "desert": (
        _ground_desert,
        lambda r, n: 0.2 + np.clip(6.0 * _noise(r, n, 8, 3, dims=1) - 2.0, 0.0, 2.6),
        (176, 104, 72),
        0.5,
    ),
    "snowfield": (
        _ground_snow,
        lambda r, n: _sky_rolling(r, n, 0.5, 6.0, 12, 4, power=2.0),
        (214, 220, 232),
        0.4,
    ),
    "plain": (_ground_plain, lambda r, n: np.zeros(n), (96, 128, 104), 0.0),
}
#: Scenery sets per split (disjoint). Training uses the first ``num_train_sceneries`` (default 2).
TRAIN_SCENERIES: tuple[str, ...] = ("meadow", "farmland", "steppe")
UNSEEN_SCENERIES: tuple[str, ...] = ("autumn_forest", "desert", "snowfield")
SKYLINE_BINS = 1440


@functools.cache
def make_scenery(name: str) -> Scenery:
    """Build a scenery; each name always gives the same textures (a fixed asset, like a video).

    Cached and shared between environments: treat it as read-only.
    """
    if name not in _SCENERY_SPECS:
        raise ValueError(f"unknown scenery {name!r}; known: {sorted(_SCENERY_SPECS)}")
    ground_fn, sky_fn, sky_col, gust = _SCENERY_SPECS[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    ground = np.clip(ground_fn(rng, TEX_SIZE), 0, 255).astype(np.float32)
    return Scenery(
        name=name,
        ground=_mips(ground, MIP_LEVELS),
        skyline=np.radians(np.asarray(sky_fn(rng, SKYLINE_BINS), dtype=np.float32)),
        skyline_color=np.asarray(sky_col, dtype=np.float32),
        gust=gust,
    )


# --------------------------------------------------------------------------------------------
# The top-down raster of the track
# --------------------------------------------------------------------------------------------

RASTER_PX_PER_M = 5.0
SHOULDER_M = 1.5


class TrackRaster:
    """Top-down picture of the road (drawn once with pygame) and its mip levels.

    Level ``l`` has ``RASTER_PX_PER_M / 2**l`` px/m. ``rgba[l]`` is ``(H_l, W_l, 4)`` uint8: the road
    colour premultiplied by its coverage, and the coverage of road + shoulder (alpha, 0-255). Where
    the coverage is 0 (and off the raster) the scenery shows.
    """

    def __init__(self, network: RoadNetwork, margin: float = 20.0) -> None:
        lanes: list[AbstractLane] = [
            lane for tos in network.graph.values() for ls in tos.values() for lane in ls
        ]
        pts = np.array([lane.position(s, 0.0) for lane in lanes for s in np.linspace(0, lane.length, 16)])
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        ppm = RASTER_PX_PER_M
        align = 2 ** (MIP_LEVELS - 1)
        w = int(math.ceil((hi[0] - lo[0]) * ppm / align) * align)
        h = int(math.ceil((hi[1] - lo[1]) * ppm / align) * align)
        self.origin, self.ppm, self.size = lo, ppm, (h, w)

        def px(p: np.ndarray) -> tuple[float, float]:
            return (float((p[0] - lo[0]) * ppm), float((p[1] - lo[1]) * ppm))

        def band(lane: AbstractLane, lat0: float, lat1: float, s0: float = -0.5, s1: float | None = None):
            s1 = lane.length + 0.5 if s1 is None else s1
            s = np.linspace(s0, s1, max(2, int((s1 - s0) / 0.5) + 1))
            a = [px(lane.position(si, lat0)) for si in s]
            b = [px(lane.position(si, lat1)) for si in reversed(s)]
            return a + b

        color = pygame.Surface((w, h))
        mask = pygame.Surface((w, h))
        color.fill((74, 74, 77))
        mask.fill((0, 0, 0))
        for lane in lanes:
            half = lane.width_at(0) / 2
            pygame.draw.polygon(mask, (255, 255, 255), band(lane, -half, half))
            for side, lt in enumerate(lane.line_types):
                if lt != LineType.CONTINUOUS:
                    continue
                sgn = -1 if side == 0 else 1  # line_types[0] is the left (negative lateral) edge
                poly = band(lane, sgn * half, sgn * (half + SHOULDER_M))
                pygame.draw.polygon(mask, (255, 255, 255), poly)
                pygame.draw.polygon(color, (124, 116, 102), poly)
        for lane in lanes:
            half = lane.width_at(0) / 2
            for side, lt in enumerate(lane.line_types):
                sgn = -1 if side == 0 else 1
                if lt == LineType.CONTINUOUS:
                    # The inner edge line is yellow, the outer white (a cue for which side is which).
                    c = (214, 184, 60) if side == 0 else (236, 236, 230)
                    pygame.draw.polygon(color, c, band(lane, sgn * (half - 0.45), sgn * (half - 0.2), 0.0))
                elif lt == LineType.STRIPED:
                    for s0 in np.arange(0.0, lane.length - 1.0, 12.0):  # 4 m dashes every 12 m
                        s1 = min(s0 + 4.0, lane.length)
                        poly = band(lane, sgn * half - 0.1, sgn * half + 0.1, s0, s1)
                        pygame.draw.polygon(color, (236, 236, 230), poly)
        rgb = pygame.surfarray.array3d(color).transpose(1, 0, 2).astype(np.float32)
        cov = pygame.surfarray.array3d(mask)[:, :, 0].T.astype(np.float32) / 255.0
        grain = _noise(np.random.default_rng(7), 256, 64, 2)
        reps = (h // 256 + 1, w // 256 + 1)
        rgb *= (0.94 + 0.12 * np.tile(grain, reps)[:h, :w])[..., None]  # asphalt grain
        # Level l: RGB premultiplied by coverage, and coverage, as one uint8 RGBA image (and flat).
        self.rgba: list[np.ndarray] = []
        for p, c in zip(_mips(rgb * cov[..., None], MIP_LEVELS), _mips(cov, MIP_LEVELS), strict=True):
            self.rgba.append(
                np.clip(np.concatenate([p, 255 * c[..., None]], axis=-1), 0, 255).astype(np.uint8)
            )
        self.rgba_flat = [a.reshape(-1, 4) for a in self.rgba]


@functools.lru_cache(maxsize=4)
def track_raster(ring: RingHighway) -> TrackRaster:
    """The (cached, read-only) raster of ``ring``: drawing it takes a few hundred ms."""
    return TrackRaster(ring.network())


# --------------------------------------------------------------------------------------------
# Lighting from the weather
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Light:
    ambient: float
    sun: float
    tint: np.ndarray
    sun_dir: np.ndarray  # world frame (x, y, z)
    zenith: np.ndarray
    horizon: np.ndarray
    fog_color: np.ndarray
    visibility: float
    fog_start: float
    cloud_cover: float
    rain: float
    wet: float
    wind: float


def _smooth01(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)


def lighting(w: Weather) -> _Light:
    """Turn CARLA-style weather into the stand-in's light/sky/fog parameters."""
    alt, cloud = w.sun_altitude_angle, w.cloudiness / 100.0
    day = _smooth01((alt + 15.0) / 40.0)  # 0 at -15 deg (dark), 1 from 25 deg up
    warm = _smooth01(1.0 - (alt - 2.0) / 25.0) * (1.0 - 0.6 * cloud)  # dawn/dusk colour
    dusk = _smooth01(-alt / 10.0)  # below the horizon: blue hour
    sun = max(math.sin(math.radians(max(alt, 0.0))), 0.0) ** 0.5 * (1.0 - 0.8 * cloud)
    ambient = 0.18 + 0.5 * day * (1.0 - 0.25 * cloud)
    tint = (1 - warm) * np.ones(3) + warm * np.array([1.0, 0.76, 0.52])
    tint = (1 - dusk) * tint + dusk * np.array([0.7, 0.78, 1.0])
    az, el = math.radians(w.sun_azimuth_angle), math.radians(alt)
    sun_dir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    zen = np.array([64, 118, 204.0]) * (1 - cloud) + np.array([148, 152, 160.0]) * cloud
    hor = np.array([176, 204, 236.0]) * (1 - cloud) + np.array([196, 196, 200.0]) * cloud
    hor = (1 - warm) * hor + warm * np.array([250, 156, 90.0])
    zen = (1 - warm) * zen + warm * np.array([96, 100, 160.0])
    sky_level = 0.2 + 0.8 * day
    fog = w.fog_density / 100.0
    rain = w.precipitation / 100.0
    vis = (1400.0 * (1.0 - 0.97 * fog) ** 2 + 20.0) * (1.0 - 0.6 * rain)
    return _Light(
        ambient=ambient,
        sun=sun,
        tint=tint.astype(np.float32),
        sun_dir=sun_dir,
        zenith=(zen * sky_level).astype(np.float32),
        horizon=(hor * sky_level).astype(np.float32),
        fog_color=(hor * sky_level * (0.85 + 0.15 * fog)).astype(np.float32),
        visibility=vis,
        fog_start=max(w.fog_distance, 0.0),
        cloud_cover=cloud,
        rain=rain,
        wet=max(w.wetness, w.precipitation_deposits) / 100.0,
        wind=w.wind_intensity / 100.0,
    )


# --------------------------------------------------------------------------------------------
# The five pseudo-cameras
# --------------------------------------------------------------------------------------------

CLOUD_HEIGHT_M = 1200.0
CLOUD_TILE_M = 5000.0
GUST_TILE_M = 160.0
VIEW_RANGE_M = 150.0
_CAR_COLORS = np.array(
    [
        (200, 30, 30),
        (30, 60, 160),
        (230, 230, 230),
        (40, 40, 44),
        (150, 150, 156),
        (220, 180, 40),
        (20, 110, 60),
        (110, 20, 40),
        (240, 120, 20),
        (80, 140, 200),
    ],
    dtype=np.float32,
)


class PanoramaRenderer:
    """Five ground-plane pinhole cameras around the ego, rendered from a :class:`TrackRaster`.

    All per-pixel geometry is a lookup table in the car's frame (x forward, y right, z up), laid
    out like the stitched observation, ``(S, 5S)``; :meth:`render` returns ``(S, 5S, 3)`` uint8.
    Ground rays are kept sorted by mip level so each level is one contiguous slice, and every
    texture lookup is a flat ``np.take`` (the per-step cost is a few ms for 35k pixels).
    """

    def __init__(self, size: int, raster: TrackRaster, rng: np.random.Generator) -> None:
        if size < 8:
            raise ValueError(f"image_size must be >= 8, got {size}")
        self.size, self.raster = size, raster
        S, h = size, CAMERA_HEIGHT_M
        t = math.tan(math.radians(CAMERA_FOV_DEG) / 2)
        xs = ((np.arange(S) + 0.5) / S * 2 - 1) * t  # to the right
        ys = (1 - (np.arange(S) + 0.5) / S * 2) * t  # up
        p = math.radians(CAMERA_PITCH_DEG)
        views = []
        for yaw in np.radians(CAMERA_YAWS_DEG):
            f = np.array([math.cos(p) * math.cos(yaw), math.cos(p) * math.sin(yaw), math.sin(p)])
            r = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
            u = np.array([-math.sin(p) * math.cos(yaw), -math.sin(p) * math.sin(yaw), math.cos(p)])
            d = f[None, None] + xs[None, :, None] * r[None, None] + ys[:, None, None] * u[None, None]
            views.append(d / np.linalg.norm(d, axis=-1, keepdims=True))
        dirs = tile_views(np.stack(views))  # (S, 5S, 3), the observation's layout
        self.shape = dirs.shape[:2]
        d = dirs.reshape(-1, 3)
        ground = np.nonzero(d[:, 2] < -1e-4)[0]
        g_t = h / -d[ground, 2]  # ray length to the ground
        g_off = d[ground, :2] * g_t[:, None]  # ground point in the car frame
        # Ground footprint of one pixel (m) picks the mip level: ~ dist^2 * pixel angle / height.
        dist = np.linalg.norm(g_off, axis=1)
        foot = dist**2 * (math.radians(CAMERA_FOV_DEG) / S) / h
        level = np.clip(np.floor(np.log2(np.maximum(foot * raster.ppm, 1.0))), 0, MIP_LEVELS - 1)
        order = np.argsort(level, kind="stable")
        self.ground = ground[order]
        self.level_slices = [
            slice(int(np.searchsorted(level[order], lv)), int(np.searchsorted(level[order], lv + 1)))
            for lv in range(MIP_LEVELS)
        ]
        self.g_dir = d[self.ground].astype(np.float32)
        self.g_t = g_t[order].astype(np.float32)
        self.g_off = g_off[order].astype(np.float32)
        self.g_tz_near = ((VEHICLE_HEIGHT - h) / self.g_dir[:, 2]).astype(np.float32)  # box top slab
        g_col = self.ground % self.shape[1]
        self.col_order = np.argsort(g_col, kind="stable")  # ground rays grouped by image column
        self.col_start = np.searchsorted(g_col[self.col_order], np.arange(self.shape[1] + 1))
        self.sky = np.nonzero(d[:, 2] >= -1e-4)[0]
        sd = d[self.sky]
        self.s_dir = sd.astype(np.float32)
        self.s_elev = np.arcsin(np.clip(sd[:, 2], -1, 1)).astype(np.float32)
        self.s_grad = (np.clip(self.s_elev / (np.pi / 2), 0, 1) ** 0.5).astype(np.float32)
        self.s_bins = (np.arctan2(sd[:, 1], sd[:, 0]) / (2 * np.pi) * SKYLINE_BINS).astype(np.float32)
        zc = np.maximum(sd[:, 2], 0.02)
        self.s_cloud = (sd[:, :2] / zc[:, None] * CLOUD_HEIGHT_M).astype(np.float32)  # on the cloud layer
        self.s_cloud_fade = np.clip(self.s_elev / 0.12, 0, 1).astype(np.float32)  # far clouds alias
        self.s_haze = np.exp(-np.maximum(self.s_elev, 0) / 0.35).astype(np.float32)
        az = np.arctan2(dirs[..., 1], dirs[..., 0])
        self.col_az_min, self.col_az_max = az.min(axis=0), az.max(axis=0)
        # Noise shared by all sceneries: clouds (and their shadows on the ground) and gusts.
        self.cloud_tex = _noise(rng, 256, 3, 4).ravel()
        self.gust_tex = _noise(rng, 64, 4, 3).ravel()
        self.rain_layer = self._rain_layer(rng)

    def _rain_layer(self, rng: np.random.Generator) -> np.ndarray:
        """Streaks (alpha in [0, 1]) on a ``(2S, 5S)`` sheet, scrolled a random amount each frame."""
        H, W = 2 * self.size, self.shape[1]
        layer = np.zeros((H, W), dtype=np.float32)
        n = int(0.015 * H * W)
        r0, c0 = rng.integers(0, H, n), rng.integers(0, W, n)
        length = rng.integers(max(2, self.size // 20), max(4, self.size // 9), n)
        for k in range(int(length.max())):  # loop over streak length, vectorised over streaks
            on = k < length
            rows, cols = (r0 + k) % H, (c0 + k // 4) % W  # slight slant, as if blown by wind
            layer[rows[on], cols[on]] = 0.55 + 0.45 * rng.random(int(on.sum()))
        return layer

    @staticmethod
    def _tile_lookup(tex: np.ndarray, side: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Nearest lookup in a flat periodic ``side x side`` texture at texel coords (u, v)."""
        m = side - 1  # sides are powers of two: & is the periodic wrap
        return np.take(tex, (v.astype(np.int64) & m) * side + (u.astype(np.int64) & m), axis=0)

    def render(
        self,
        pose: tuple[float, float, float],
        others: list[tuple[float, float, float, int]],
        weather: Weather,
        scenery: Scenery,
        time_s: float,
        cloud_offset: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """One stitched frame.

        Args:
            pose: ego ``(x, y, heading)`` in highway-env world coordinates (m, rad).
            others: ``(x, y, heading, colour index)`` of the other cars.
            weather: current weather (sets light, sky, fog, rain).
            scenery: ground texture and skyline around the road.
            time_s: episode time, s (animates the gusts).
            cloud_offset: ``(2,)`` m, how far the wind has carried the clouds.
            rng: draws the rain streak phase.

        Returns:
            ``(S, 5S, 3)`` uint8, views left to right at yaw -120, -60, 0, 60, 120.
        """
        ex, ey, th = pose
        c, s = math.cos(th), math.sin(th)
        L = lighting(weather)
        R = self.raster

        # ---- ground: road raster over the scenery texture, one contiguous slice per mip level ----
        off = self.g_off
        wx = np.float32(ex) + np.float32(c) * off[:, 0] - np.float32(s) * off[:, 1]
        wy = np.float32(ey) + np.float32(s) * off[:, 0] + np.float32(c) * off[:, 1]
        g = np.empty((len(wx), 3), dtype=np.float32)
        cov = np.empty(len(wx), dtype=np.float32)
        for lv, sl in enumerate(self.level_slices):
            if sl.stop <= sl.start:
                continue
            h_l, w_l = R.rgba[lv].shape[:2]
            scale = np.float32(R.ppm / 2**lv)
            # The raster's border is all scenery (coverage 0), so clamping is the right "outside".
            rr = np.clip(((wy[sl] - R.origin[1]) * scale).astype(np.int64), 0, h_l - 1)
            cc = np.clip(((wx[sl] - R.origin[0]) * scale).astype(np.int64), 0, w_l - 1)
            px = np.take(R.rgba_flat[lv], rr * w_l + cc, axis=0).astype(np.float32)
            side = scenery.ground_side[lv]
            ts = np.float32(TEX_PX_PER_M / 2**lv)
            nature = self._tile_lookup(scenery.ground_flat[lv], side, wx[sl] * ts, wy[sl] * ts)
            cv = px[:, 3] * np.float32(1 / 255)
            cov[sl] = cv
            g[sl] = px[:, :3] + (1.0 - cv)[:, None] * nature
        if scenery.gust > 0:  # wind gusts sweep over grass and leaves: a moving brightness ripple
            gs = np.float32(64 / GUST_TILE_M)
            gust = self._tile_lookup(self.gust_tex, 64, (wx - 9.0 * time_s) * gs, (wy + 4.0 * time_s) * gs)
            amp = 0.28 * scenery.gust * (0.25 + L.wind)
            g *= (1.0 + amp * (gust - 0.5) * (1.0 - cov))[:, None]
        if L.wet > 0:  # a wet road is darker
            g *= (1.0 - 0.38 * L.wet * cov)[:, None]
        # Cloud shadows drift over everything on the ground.
        cs = np.float32(256 / CLOUD_TILE_M)
        shade = self._cloud_density(
            self._tile_lookup(self.cloud_tex, 256, (wx + cloud_offset[0]) * cs, (wy + cloud_offset[1]) * cs),
            L.cloud_cover,
        )
        sun_ground = (L.sun * max(L.sun_dir[2], 0.0) ** 0.5) * (1.0 - 0.85 * shade)
        g *= (L.ambient + 0.75 * sun_ground)[:, None] * L.tint[None, :]
        depth = self.g_t.copy()

        # ---- other cars: boxes hit by the ground rays of the columns that can see them ----------
        sun_e = np.array(
            [c * L.sun_dir[0] + s * L.sun_dir[1], -s * L.sun_dir[0] + c * L.sun_dir[1], L.sun_dir[2]]
        )
        for ox_, oy_, oh, color_idx in others:
            dxw, dyw = ox_ - ex, oy_ - ey
            qx, qy = c * dxw + s * dyw, -s * dxw + c * dyw  # the car's position in the ego frame
            dist = math.hypot(qx, qy)
            if dist > VIEW_RANGE_M:
                continue
            bearing = math.atan2(qy, qx)
            half = math.asin(min(1.0, 3.0 / max(dist, 1e-6))) + 0.02
            cols = np.zeros(self.shape[1], dtype=bool)
            for b in (bearing - 2 * np.pi, bearing, bearing + 2 * np.pi):
                cols |= (self.col_az_max >= b - half) & (self.col_az_min <= b + half)
            idx = np.flatnonzero(cols)
            if idx.size == 0:
                continue
            # Runs of consecutive columns -> slices of the column-grouped ray order.
            breaks = np.flatnonzero(np.diff(idx) > 1)
            starts, ends = np.r_[idx[0], idx[breaks + 1]], np.r_[idx[breaks], idx[-1]] + 1
            sel = np.concatenate(
                [
                    self.col_order[self.col_start[a] : self.col_start[b]]
                    for a, b in zip(starts, ends, strict=True)
                ]
            )
            color = _CAR_COLORS[color_idx % len(_CAR_COLORS)]
            self._hit_box(sel, qx, qy, oh - th, color, L, sun_e, g, depth)

        # ---- fog over the ground and the cars, by distance --------------------------------------
        f = 1.0 - np.exp(-np.maximum(depth - L.fog_start, 0.0) / np.float32(L.visibility))
        g = g * (1 - f)[:, None] + f[:, None] * L.fog_color[None, :]

        # ---- sky: gradient, clouds, skyline, sun ------------------------------------------------
        k = self.s_grad
        sky = L.horizon[None, :] * (1 - k)[:, None] + L.zenith[None, :] * k[:, None]
        sc = self.s_cloud
        cu = (sc[:, 0] * np.float32(c) - sc[:, 1] * np.float32(s) + np.float32(ex + cloud_offset[0])) * cs
        cw = (sc[:, 0] * np.float32(s) + sc[:, 1] * np.float32(c) + np.float32(ey + cloud_offset[1])) * cs
        dens = self._cloud_density(self._tile_lookup(self.cloud_tex, 256, cu, cw), L.cloud_cover)
        dens *= self.s_cloud_fade
        cloud_col = (235.0 - 110.0 * L.cloud_cover) * (L.ambient + 0.5 * L.sun) * L.tint
        sky += dens[:, None] * (cloud_col[None, :] - sky)
        bins = (self.s_bins + np.float32(th / (2 * np.pi) * SKYLINE_BINS)).astype(np.int64) % SKYLINE_BINS
        hill = self.s_elev < np.take(scenery.skyline, bins)
        hill_col = 0.55 * scenery.skyline_color * (L.ambient + 0.6 * L.sun) * L.tint + 0.45 * L.horizon
        sky[hill] = hill_col
        if L.sun_dir[2] > -0.05:  # sun disc and glow, behind the skyline and dimmed by clouds
            cosg = np.maximum(self.s_dir @ sun_e.astype(np.float32), 0.0)
            c2 = cosg * cosg
            c8 = c2 * c2
            c8 *= c8
            glow = (c8 * c8 * c8 * c8 * 0.6 + (cosg > 0.9993) * 1.5) * (1 - 0.9 * L.cloud_cover)  # ~cos^64
            glow[hill] = 0.0
            sky += glow[:, None] * np.array([255.0, 236.0, 200.0], dtype=np.float32)[None, :]
        # Fog and rain haze over the sky, strongest at the horizon.
        fs = min(1.0, 1.2 * (1.0 - min(L.visibility / 1400.0, 1.0))) * self.s_haze
        sky += fs[:, None] * (L.fog_color[None, :] - sky)

        out = np.empty((self.shape[0] * self.shape[1], 3), dtype=np.float32)
        out[self.ground] = g
        out[self.sky] = sky
        out = out.reshape(*self.shape, 3)
        # ---- rain: streaks in front of everything ------------------------------------------------
        if L.rain > 0.01:
            o = int(rng.integers(0, self.size))
            a = self.rain_layer[o : o + self.size, :, None] * np.float32(0.6 * min(1.0, 1.3 * L.rain))
            streak = (0.6 * L.horizon + 70.0).astype(np.float32)[None, None, :]
            out += a * (streak - out)
        return np.clip(out, 0, 255).astype(np.uint8)

    @staticmethod
    def _cloud_density(noise: np.ndarray, cover: float) -> np.ndarray:
        lo = np.float32(1.0 - 1.05 * cover)
        return np.clip((noise - lo) * np.float32(4.0), 0.0, 1.0) * np.float32(min(1.0, 4.0 * cover))

    def _hit_box(
        self,
        sel: np.ndarray,
        qx: float,
        qy: float,
        rel_heading: float,
        color: np.ndarray,
        L: _Light,
        sun_e: np.ndarray,
        g: np.ndarray,
        depth: np.ndarray,
    ) -> None:
        """Slab test of the selected ground rays against one car box; paints hits into ``g``/``depth``."""
        ca, sa = math.cos(rel_heading), math.sin(rel_heading)
        d = self.g_dir[sel]
        dx = ca * d[:, 0] + sa * d[:, 1]  # ray direction in the car's frame
        dy = -sa * d[:, 0] + ca * d[:, 1]
        ox, oy = -(ca * qx + sa * qy), -(-sa * qx + ca * qy)  # the camera in the car's frame
        hl, hw = Vehicle.LENGTH / 2, Vehicle.WIDTH / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            tx1, tx2 = (-hl - ox) / dx, (hl - ox) / dx
            ty1, ty2 = (-hw - oy) / dy, (hw - oy) / dy
        txn, txf = np.minimum(tx1, tx2), np.maximum(tx1, tx2)
        tyn, tyf = np.minimum(ty1, ty2), np.maximum(ty1, ty2)
        tzn, tzf = self.g_tz_near[sel], self.g_t[sel]
        tn = np.maximum(np.maximum(txn, tyn), tzn)
        tf = np.minimum(np.minimum(txf, tyf), tzf)
        hit = (tn <= tf) & (tn > 0) & (tn < depth[sel])
        if not hit.any():
            return
        j = sel[hit]
        tn, txn, tyn, tzn = tn[hit], txn[hit], tyn[hit], tzn[hit]
        # Face normal in the car frame -> ego frame, for sun shading.
        nx = np.where(tn == txn, -np.sign(dx[hit]), 0.0)
        ny = np.where((tn == tyn) & (tn != txn), -np.sign(dy[hit]), 0.0)
        nz = np.where((tn == tzn) & (tn != txn) & (tn != tyn), 1.0, 0.0)
        ne = np.stack([ca * nx - sa * ny, sa * nx + ca * ny, nz], axis=1)
        shade = L.ambient + 0.8 * L.sun * np.maximum(ne @ sun_e, 0.0)
        z = CAMERA_HEIGHT_M + tn * self.g_dir[j, 2]
        glass = (nz == 0) & (z > 0.95)
        base = np.where(glass[:, None], np.array([38.0, 46.0, 58.0])[None, :], color[None, :])
        g[j] = base * shade[:, None] * L.tint[None, :]
        depth[j] = tn


# --------------------------------------------------------------------------------------------
# The environment
# --------------------------------------------------------------------------------------------


class HighwayDrivingEnv:
    """The driving stand-in as a :class:`~sarl.envs.base.PixelEnv` (NOT CARLA; see module doc).

    Observation ``(3 * frame_stack, S, 5S)`` uint8 (S = ``image_size``), action float32
    ``[steer, throttle_brake]`` in [-1, 1]. One step = ``action_repeat`` simulator steps of 0.05 s
    with one render at the end; the reward is the paper's, summed over those steps.
    """

    action_dim = 2

    def __init__(
        self,
        split: str = "train",
        seed: int = 0,
        *,
        image_size: int = 84,
        frame_stack: int = 3,
        action_repeat: int = DRIVING_ACTION_REPEAT,
        num_vehicles: int = 10,
        limits: EpisodeLimits | None = None,
        distractions: bool = True,
        dynamic: bool = True,
        num_train_sceneries: int = 2,
        ring: RingHighway | None = None,
        weather_period: int = 250,
    ) -> None:
        self.split = check_split(split)
        if action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        if num_vehicles < 0:
            raise ValueError(f"num_vehicles must be >= 0, got {num_vehicles}")
        if not 1 <= num_train_sceneries <= len(TRAIN_SCENERIES):
            raise ValueError(
                f"num_train_sceneries (env.num_train_videos) must be in 1..{len(TRAIN_SCENERIES)} "
                f"for driving, got {num_train_sceneries}"
            )
        self.image_size, self.action_repeat = image_size, action_repeat
        self.obs_shape = (3 * frame_stack, image_size, 5 * image_size)
        self.limits = limits or EpisodeLimits()
        self.distractions = distractions
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._sim = _RingSim(config={"other_vehicles": num_vehicles, "ring": ring or RingHighway()})
        self._sim.enable_auto_render = False  # no viewer is ever drawn (SPEC §6)
        self._raster = track_raster(self._sim.config["ring"])
        self._renderer = PanoramaRenderer(image_size, self._raster, np.random.default_rng(seed + 7_919))
        if distractions:
            names = TRAIN_SCENERIES[:num_train_sceneries] if split == "train" else UNSEEN_SCENERIES
            self._weather = WeatherSchedule(split, self._rng, period=weather_period, dynamic=dynamic)
        else:
            names = ("plain",)
            self._weather = WeatherSchedule(
                split, self._rng, dynamic=False, keyframes={"static": STATIC_WEATHER}
            )
        self._sceneries = [make_scenery(n) for n in names]
        self.dynamic = dynamic and distractions  # no distractions: nothing moves but traffic
        self._frames = FrameStack(frame_stack, image_size, 5 * image_size)
        self._episode = -1
        self._done = True
        self._needs_seed = True
        self._colors: dict[int, int] = {}

    # -- PixelEnv -------------------------------------------------------------------------------

    @property
    def sim(self) -> _RingSim:
        """The underlying highway-env environment (for tests and inspection)."""
        return self._sim

    @property
    def scenery(self) -> str:
        return self._scenery.name

    def reset(self) -> np.ndarray:
        """New episode: new traffic, the next scenery, a new weather sequence. ``(3k, S, 5S)`` uint8."""
        if self._needs_seed:
            self._sim.reset(seed=self._seed)
            self._needs_seed = False
        else:
            self._sim.reset()
        self._sim.enable_auto_render = False
        self._episode += 1
        if self.split == "train":
            self._scenery = self._sceneries[self._episode % len(self._sceneries)]
        else:
            self._scenery = self._sceneries[int(self._rng.integers(len(self._sceneries)))]
        self._weather.new_episode()
        ang = self._rng.uniform(0, 2 * np.pi)
        self._wind_dir = np.array([math.cos(ang), math.sin(ang)])
        self._cloud_offset = self._rng.uniform(0, CLOUD_TILE_M, 2)
        self._colors = {id(v): int(self._rng.integers(len(_CAR_COLORS))) for v in self._sim.road.vehicles}
        self._steps = 0
        self._stuck = 0
        self._crashed_before = False
        self._log = DrivingLog()
        self._done = False
        return self._frames.reset(self._render())

    def step(self, action: np.ndarray) -> StepResult:
        """Apply ``[steer, throttle_brake]`` for ``action_repeat`` simulator steps (stops early at an end)."""
        if self._done:
            raise RuntimeError("step() on a finished episode: call reset() first")
        control = decode_action(action)
        ego = self._sim.vehicle
        sums = {"progress": 0.0, "impulse_penalty": 0.0, "steer_penalty": 0.0}
        reward, impulse_sum = 0.0, 0.0
        end = None
        for _ in range(self.action_repeat):
            # ContinuousAction's linear map cannot say "negative pedal = brake to a stop", so the
            # command goes to the vehicle directly; road.act() keeps it (Vehicle.act(None) is a no-op).
            ego.act(
                {
                    "acceleration": pedal_acceleration(control, ego.speed),
                    "steering": control.steer * MAX_STEER_RAD,
                }
            )
            self._sim.road.act()
            self._sim.road.step(SIM_DT)
            self._steps += 1
            impulse = self._new_contact_impulse()
            terms = reward_terms(self._ego_velocity(), self._lane_direction(), impulse, control.steer)
            self._log.append(terms, control, impulse)
            reward += terms.reward
            impulse_sum += impulse
            for k in sums:
                sums[k] += getattr(terms, k)
            self._stuck = update_stuck(self._stuck, ego.speed, self.limits)
            self._advance_wind()
            end = episode_end(
                self._steps, impulse, not ego.on_road, self._stuck, self.limits, crashed=bool(ego.crashed)
            )
            if end.done:
                break
        assert end is not None
        obs = self._frames.push(self._render())
        info: dict[str, Any] = {
            "backend": BACKEND_NAME,
            "speed": float(ego.speed),
            "collision_impulse": impulse_sum,
            "reward_terms": sums,
            "sim_steps": self._steps,
            "scenery": self._scenery.name,
            "weather": self._weather.label(self._steps),
            "end_reason": end.reason,
        }
        if end.done:
            self._done = True
        return finish_step(obs, reward, end, self._log, info)

    def close(self) -> None:
        self._sim.close()

    # -- internals ------------------------------------------------------------------------------

    def _ego_velocity(self) -> np.ndarray:
        """Velocity of the bicycle model's centre (heading + slip angle), m/s."""
        ego = self._sim.vehicle
        beta = math.atan(0.5 * math.tan(ego.action["steering"]))
        return ego.speed * np.array([math.cos(ego.heading + beta), math.sin(ego.heading + beta)])

    def _lane_direction(self) -> np.ndarray:
        """Unit direction of the lane the ego is closest to, at its position."""
        ego = self._sim.vehicle
        longitudinal, _ = ego.lane.local_coordinates(ego.position)
        h = ego.lane.heading_at(longitudinal)
        return np.array([math.cos(h), math.sin(h)])

    def _new_contact_impulse(self) -> float:
        """Derived impulse (N s) of a contact that began this step, 0 otherwise.

        highway-env sets ``crashed`` (for good) when two boxes overlap, and the cars' velocities at
        that step are still the pre-contact ones (they start braking on the next step).
        """
        ego = self._sim.vehicle
        if not ego.crashed or self._crashed_before:
            return 0.0
        self._crashed_before = True
        v_e = self._ego_velocity()
        poly = ego.polygon()
        zero = np.zeros(2)
        others = [o for o in (*self._sim.road.vehicles, *self._sim.road.objects) if o is not ego]
        touching = [o for o in others if he_utils.are_polygons_intersecting(poly, o.polygon(), zero, zero)[0]]
        if not touching and others:  # pushed apart already by highway-env's impact: take the nearest
            touching = [min(others, key=lambda o: float(np.linalg.norm(o.position - ego.position)))]
        total = 0.0
        for o in touching:
            static = isinstance(o, Obstacle) or not hasattr(o, "speed")
            v_o = np.zeros(2) if static else np.asarray(o.velocity, dtype=np.float64)
            total += contact_impulse(v_e, v_o, VEHICLE_MASS, None if static else VEHICLE_MASS)
        return total

    def _advance_wind(self) -> None:
        if not self.dynamic:  # one still picture of the distractions per episode
            return
        w = self._weather.at(self._steps)
        speed = 2.0 + 18.0 * w.wind_intensity / 100.0  # m/s at cloud height
        self._cloud_offset = self._cloud_offset + self._wind_dir * speed * SIM_DT

    def _render(self) -> np.ndarray:
        ego = self._sim.vehicle
        others = []
        for v in self._sim.road.vehicles:
            if v is ego:
                continue
            if id(v) not in self._colors:
                self._colors[id(v)] = int(self._rng.integers(len(_CAR_COLORS)))
            others.append((float(v.position[0]), float(v.position[1]), float(v.heading), self._colors[id(v)]))
        t = self._steps * SIM_DT if self.dynamic else 0.0
        return self._renderer.render(
            (float(ego.position[0]), float(ego.position[1]), float(ego.heading)),
            others,
            self._weather.at(self._steps),
            self._scenery,
            t,
            self._cloud_offset,
            self._rng,
        )

    def render_frame(self) -> np.ndarray:
        """The current stitched frame, ``(S, 5S, 3)`` uint8 (the newest frame of the stack)."""
        return self._frames.obs()[-3:].transpose(1, 2, 0).copy()


def lane_keeping_action(env: HighwayDrivingEnv, target_speed: float = 15.0) -> np.ndarray:
    """A scripted driver that reads the simulator state (not the pixels): follows its lane at
    ``target_speed``. For sanity checks of the task's scale (docs/driving.md) and the picture script.

    Returns float32 ``[steer, throttle_brake]``.
    """
    ego = env.sim.vehicle
    lane = ego.lane
    s, lateral = lane.local_coordinates(ego.position)
    err = (lane.heading_at(s + 5.0) - ego.heading + math.pi) % (2 * math.pi) - math.pi
    steer = float(np.clip((1.5 * err - 0.15 * lateral) / MAX_STEER_RAD, -1.0, 1.0))
    pedal = float(np.clip(0.5 * (target_speed - ego.speed), -1.0, 1.0))
    return np.array([steer, pedal], dtype=np.float32)
