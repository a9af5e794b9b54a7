"""The weather both driving backends share: keyframes per split, interpolated over an episode
(:class:`WeatherSchedule`). The CARLA adapter sets a :class:`Weather` on the server; the stand-in
turns it into image effects (:mod:`sarl.envs.driving.lighting`). Units: degrees for sun angles,
0-100 for the rest, as ``carla.WeatherParameters``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from sarl.envs.base import check_split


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
