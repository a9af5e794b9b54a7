"""The stand-in's lighting: CARLA-style weather turned into light level, tint, sky, fog and rain.

Part of the embedded driving stand-in (:mod:`sarl.envs.driving.highway`; docs/driving.md). The
weather comes from :class:`~.common.WeatherSchedule` (the schedule the CARLA adapter sends to its
server); :func:`lighting` gives the renderer (:mod:`sarl.envs.driving.panorama`) the light level and
tint from the sun altitude, sun direction, cloud cover, fog distance, rain and a wet road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .weather import Weather


@dataclass(frozen=True)
class Light:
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


def lighting(w: Weather) -> Light:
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
    return Light(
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
