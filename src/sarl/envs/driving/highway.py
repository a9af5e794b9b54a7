"""The embedded driving task: a STAND-IN for the paper's CARLA experiment, built on highway-env.

Its numbers are NOT CARLA's. It exists so that the driving pipeline (five stitched 60-degree
cameras, the paper's reward, episode ends and metrics, distractions that differ between training
and evaluation) runs in tests and on laptops without a multi-GB simulator server. Every step's
``info["backend"]`` says ``"highway-standin"``; results from it must be reported as such.

The stand-in, one concern per module (docs/driving.md):

* :mod:`~.highway_sim`: the road simulation on highway-env (ring highway, traffic, the ego's pedal
  model, the derived collision impulse).
* :mod:`~.scenery`: procedural textures and the sceneries around the road (the "video"
  distraction; training and unseen sets are disjoint).
* :mod:`~.lighting`: the weather (:class:`~.common.WeatherSchedule`, the same schedule the CARLA
  adapter sends to its server) as light level, tint, sky, fog and rain. Training weathers are
  daylight, unseen ones dawn/dusk/storm (disjoint by sun altitude).
* :mod:`~.panorama`: the five ray-cast cameras (track raster, cars, sky), stitched.
* this module: the environment (:class:`HighwayDrivingEnv`) and a scripted driver
  (:func:`lane_keeping_action`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sarl.config.presets import DRIVING_ACTION_REPEAT
from sarl.envs.base import check_split

from ..wrappers import ActionRepeat, FrameStack, SimStep, check_wrapper_settings
from .common import (
    SIM_DT,
    Control,
    DrivingLog,
    EndCheck,
    EpisodeLimits,
    StepTotals,
    add_episode_metrics,
    decode_action,
    episode_end,
    reward_terms,
    update_stuck,
)
from .highway_sim import (
    MAX_STEER_RAD,
    V_MAX,
    RingHighway,
    RingSim,
    crash_impulse,
    ego_velocity,
    lane_direction,
    pedal_acceleration,
)
from .panorama import CAR_COLORS, CLOUD_TILE_M, PanoramaRenderer, track_raster
from .scenery import TRAIN_SCENERIES, UNSEEN_SCENERIES, make_scenery
from .weather import STATIC_WEATHER, WeatherSchedule

__all__ = [
    "BACKEND_NAME",
    "TRAIN_SCENERIES",
    "UNSEEN_SCENERIES",
    "V_MAX",
    "HighwayDrivingEnv",
    "HighwaySimulator",
    "RingHighway",
    "lane_keeping_action",
    "pedal_acceleration",
]

#: ``info["backend"]`` of every step: results from this task are not CARLA results.
BACKEND_NAME = "highway-standin"


class HighwayDrivingEnv(FrameStack):
    """The driving stand-in as a :class:`~sarl.envs.base.PixelEnv` (NOT CARLA; see module doc):
    ``FrameStack(ActionRepeat(HighwaySimulator(...), action_repeat), frame_stack)``.

    Observation ``(3 * frame_stack, S, 5S)`` uint8 (S = ``image_size``), action float32
    ``[steer, throttle_brake]`` in [-1, 1]. One step = ``action_repeat`` simulator steps of 0.05 s
    with one render at the end; the reward is the paper's, summed over those steps.

    Args:
        split, seed, image_size, num_vehicles, limits, distractions, dynamic, num_train_sceneries,
            ring, weather_period: those of :class:`HighwaySimulator`.
        frame_stack: frames per observation.
        action_repeat: simulator steps per agent step.

    Attributes:
        simulator: the :class:`HighwaySimulator`; its attributes (``sim``, ``scenery``,
            ``limits``, ``image_size``, ...) read through the wrappers.
    """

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
        check_split(split)
        check_wrapper_settings(action_repeat, frame_stack)
        self.simulator = HighwaySimulator(
            split,
            seed,
            image_size=image_size,
            num_vehicles=num_vehicles,
            limits=limits,
            distractions=distractions,
            dynamic=dynamic,
            num_train_sceneries=num_train_sceneries,
            ring=ring,
            weather_period=weather_period,
        )
        super().__init__(ActionRepeat(self.simulator, action_repeat), frame_stack)


class HighwaySimulator:
    """The stand-in's simulation, distractions and cameras, one simulator step at a time (a
    :class:`~sarl.envs.wrappers.Simulator`; :class:`HighwayDrivingEnv` wraps it).

    Args:
        split: ``train`` or ``unseen`` distraction sets (disjoint).
        seed: seeds traffic, weather sequences, scenery order, car colours and the rain.
        image_size: each camera's side S; frames are ``(S, 5S, 3)``.
        num_vehicles: other cars on the ring.
        limits: episode ends (:class:`~.common.EpisodeLimits`).
        distractions: sceneries and changing weather (``False``: a plain scenery at clear noon).
        dynamic: distractions change during an episode.
        num_train_sceneries: training sceneries (1-3).
        ring: the road (:class:`~.highway_sim.RingHighway`).
        weather_period: simulator steps from one weather keyframe to the next.
    """

    action_dim = 2

    def __init__(
        self,
        split: str = "train",
        seed: int = 0,
        *,
        image_size: int = 84,
        num_vehicles: int = 10,
        limits: EpisodeLimits | None = None,
        distractions: bool = True,
        dynamic: bool = True,
        num_train_sceneries: int = 2,
        ring: RingHighway | None = None,
        weather_period: int = 250,
    ) -> None:
        self.split = check_split(split)
        if num_vehicles < 0:
            raise ValueError(f"num_vehicles must be >= 0, got {num_vehicles}")
        if not 1 <= num_train_sceneries <= len(TRAIN_SCENERIES):
            raise ValueError(
                f"num_train_sceneries must be in 1..{len(TRAIN_SCENERIES)} "
                f"for driving, got {num_train_sceneries}"
            )
        self.image_size = image_size
        self.frame_shape = (image_size, 5 * image_size, 3)
        self.limits = limits or EpisodeLimits()
        self.distractions = distractions
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._sim = RingSim(config={"other_vehicles": num_vehicles, "ring": ring or RingHighway()})
        self._sim.enable_auto_render = False  # no viewer is ever drawn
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
        self._episode = -1
        self._done = True
        self._needs_seed = True
        self._colors: dict[int, int] = {}

    @property
    def sim(self) -> RingSim:
        """The underlying highway-env environment (for tests and inspection)."""
        return self._sim

    @property
    def scenery(self) -> str:
        """The current episode's scenery."""
        return self._scenery.name

    # -- Simulator (sarl.envs.wrappers) ---------------------------------------------------------

    def reset(self) -> np.ndarray:
        """New episode: new traffic, the next scenery, a new weather sequence. ``(S, 5S, 3)`` uint8."""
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
        self._colors = {id(v): int(self._rng.integers(len(CAR_COLORS))) for v in self._sim.road.vehicles}
        self._steps = 0
        self._stuck = 0
        self._crashed_before = False
        self._log = DrivingLog()
        self._done = False
        return self.render()

    def begin_step(self, action: np.ndarray) -> Control:
        """Decode ``[steer, throttle_brake]`` for this agent step's simulator steps."""
        if self._done:
            raise RuntimeError("step() on a finished episode: call reset() first")
        self._totals = StepTotals()
        self._end = EndCheck(False, False, None)
        return decode_action(action)

    def sim_step(self, control: Control) -> SimStep:
        """One simulator step of 0.05 s with ``control``: traffic, reward, episode end; no render."""
        ego = self._sim.vehicle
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
        terms = reward_terms(ego_velocity(ego), lane_direction(ego), impulse, control.steer)
        self._log.append(terms, control, impulse)
        self._totals.add(terms, impulse)
        self._stuck = update_stuck(self._stuck, ego.speed, self.limits)
        self._advance_wind()
        end = episode_end(
            self._steps, impulse, not ego.on_road, self._stuck, self.limits, crashed=bool(ego.crashed)
        )
        self._end = end
        if end.done:
            self._done = True
        return SimStep(terms.reward, end.terminated, end.truncated)

    def end_step(self) -> tuple[np.ndarray, dict[str, Any]]:
        """The one render of the agent step and its info (with the episode metrics at an end)."""
        frame = self.render()
        end = self._end
        info: dict[str, Any] = {
            "backend": BACKEND_NAME,
            "speed": float(self._sim.vehicle.speed),
            "collision_impulse": self._totals.impulse,
            "reward_terms": self._totals.terms,
            "sim_steps": self._steps,
            "scenery": self._scenery.name,
            "weather": self._weather.label(self._steps),
            "end_reason": end.reason,
        }
        return frame, add_episode_metrics(info, end, self._log)

    def render(self) -> np.ndarray:
        """The five cameras' view of the current state, stitched: ``(S, 5S, 3)`` uint8."""
        ego = self._sim.vehicle
        others = []
        for v in self._sim.road.vehicles:
            if v is ego:
                continue
            if id(v) not in self._colors:
                self._colors[id(v)] = int(self._rng.integers(len(CAR_COLORS)))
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

    def close(self) -> None:
        """Close the highway-env environment."""
        self._sim.close()

    # -- internals ------------------------------------------------------------------------------

    def _new_contact_impulse(self) -> float:
        """Derived impulse (N s) of a contact that began this step, 0 otherwise."""
        ego = self._sim.vehicle
        if not ego.crashed or self._crashed_before:
            return 0.0
        self._crashed_before = True
        return crash_impulse(ego, self._sim.road)

    def _advance_wind(self) -> None:
        if not self.dynamic:  # one still picture of the distractions per episode
            return
        w = self._weather.at(self._steps)
        speed = 2.0 + 18.0 * w.wind_intensity / 100.0  # m/s at cloud height
        self._cloud_offset = self._cloud_offset + self._wind_dir * speed * SIM_DT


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
