"""CARLA adapter for the paper's driving task (needs a running CARLA 0.9.16 server).

The setup follows the paper ("CARLA Task"/"Task Setting", Table 3; docs/driving.md):
Town04's highway loop; five RGB cameras on the roof (60 degree fov each, yaw -120/-60/0/60/120,
``image_size`` square, stitched to ``S x 5S``); synchronous mode at 0.05 s per tick; 10 autopilot
cars driven by the traffic manager (synchronous too); weather that changes every tick
(:class:`~.common.WeatherSchedule`, train and unseen keyframes disjoint); the reward
``v . u_highway * dt - 1e-4 * impulse - |steer|`` with ``u_highway`` the direction of the lane under
the car (map waypoint) and the impulse the sum of the collision sensor's ``normal_impulse``
magnitudes; episode ends at 1000 ticks, off road (no *Driving* lane under the car's centre: a
``get_waypoint(..., project_to_road=False, lane_type=Driving)`` of ``None``; Town04's shoulders
are not Driving lanes), crash (any collision impulse) or stuck.

Start a server: ``./CarlaUE4.sh -RenderOffScreen -carla-rpc-port=2000`` (CARLA 0.9.16), then
``SARL_DRIVING_BACKEND=carla CARLA_HOST=<host> CARLA_PORT=2000 sarl train ...``.

One server runs one episode at a time. Several environments of one process may share a server
(the trainer's training and evaluation environments): whichever resets takes the world, and the
one it took it from ends its episode at its next ``step`` as *truncated* with
``info["end_reason"] == "interrupted"`` (and is reset by the caller as after any episode end).
The ``carla`` module is imported only when an environment is built, so ``sarl`` imports without it.
"""

from __future__ import annotations

import math
import queue
import time
import warnings
import weakref
from dataclasses import fields
from typing import Any

import numpy as np

from sarl.config.presets import DEFAULT_CARLA_HOST, DEFAULT_CARLA_PORT, DRIVING_ACTION_REPEAT
from sarl.envs.base import check_split
from sarl.errors import SetupError

from ..base import StepResult
from ..wrappers import ActionRepeat, FrameStack, SimStep, check_wrapper_settings
from .carla_support import (
    CollisionAccumulator,
    carla_image_to_rgb,
    check_carla_versions,
    no_server_message,
    pick_npc_spawns,
)
from .common import (
    CAMERA_FOV_DEG,
    CAMERA_PITCH_DEG,
    CAMERA_YAWS_DEG,
    SIM_DT,
    Control,
    DrivingLog,
    EndCheck,
    EpisodeLimits,
    StepTotals,
    add_episode_metrics,
    decode_action,
    driving_metrics,
    episode_end,
    reward_terms,
    stitch_views,
    update_stuck,
)
from .weather import STATIC_WEATHER, Weather, WeatherSchedule

BACKEND_NAME = "carla"


def import_carla() -> Any:
    """The ``carla`` client module, or a clear ``SetupError`` telling how to install it."""
    try:
        import carla
    except ImportError as e:
        raise SetupError(
            "the CARLA backend needs the CARLA Python client: pip install 'sarl[carla]' "
            "(carla==0.9.16, Python 3.11), matching the server's version"
        ) from e
    return carla


def connect(host: str, port: int, timeout_s: float = 10.0, strict_version: bool = False) -> tuple[Any, str]:
    """Connect to a CARLA server and check versions; returns ``(client, server_version)``.

    Raises:
        SetupError: no server answered within ``timeout_s`` (message from
            :func:`~.common.no_server_message`), or the client/server versions are incompatible.
    """
    if timeout_s <= 0:
        raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
    carla = import_carla()
    client = carla.Client(host, int(port))
    client.set_timeout(float(timeout_s))
    try:
        server_version = client.get_server_version()  # the first RPC: times out without a server
    except RuntimeError as e:
        raise SetupError(no_server_message(host, port, timeout_s, str(e))) from e
    check_carla_versions(client.get_client_version(), server_version, strict=strict_version)
    return client, server_version


def to_carla_weather(w: Weather, carla: Any) -> Any:
    """A ``carla.WeatherParameters`` with every :class:`~.common.Weather` field copied over."""
    out = carla.WeatherParameters()
    for f in fields(Weather):
        setattr(out, f.name, float(getattr(w, f.name)))
    return out


def to_vehicle_control(c: Control, carla: Any) -> Any:
    """``carla.VehicleControl`` from a decoded action (one pedal axis -> throttle or brake)."""
    return carla.VehicleControl(throttle=float(c.throttle), steer=float(c.steer), brake=float(c.brake))


def same_direction_driving_lanes(wp: Any, carla: Any, limit: int = 12) -> int:
    """Driving lanes side by side with ``wp``'s lane in its direction (itself included)."""
    n = 1
    for step in ("get_left_lane", "get_right_lane"):
        cur = getattr(wp, step)()
        for _ in range(limit):
            # Lane ids of one direction share a sign; crossing to the other carriageway stops the walk.
            if cur is None or cur.lane_type != carla.LaneType.Driving or cur.lane_id * wp.lane_id <= 0:
                break
            n += 1
            cur = getattr(cur, step)()
    return n


# One record per server (host, port): which environment holds the world, how many are open, and
# the settings to restore when the last one closes.
_SERVERS: dict[tuple[str, int], dict[str, Any]] = {}


class CarlaDrivingEnv(FrameStack):
    """The paper's CARLA driving task as a :class:`~sarl.envs.base.PixelEnv`:
    ``FrameStack(ActionRepeat(CarlaSimulator(...), action_repeat), frame_stack)``.

    Observation ``(3 * frame_stack, S, 5S)`` uint8, action float32 ``[steer, throttle_brake]`` in
    [-1, 1] (positive = throttle, negative = brake). One step = ``action_repeat`` ticks of 0.05 s,
    one observation (the cameras' images of the last tick), rewards summed.

    Args:
        frame_stack: frames per observation.
        action_repeat: ticks per agent step.
        split, seed, host, port, timeout_s, image_size, num_vehicles, limits, distractions, dynamic,
            town, tm_port, strict_version, ego_blueprint, min_highway_lanes, weather_period: those
            of :class:`CarlaSimulator`.

    Attributes:
        simulator: the :class:`CarlaSimulator`; its attributes (``world``, ``client``, ``map``,
            ``limits``, ...) read through the wrappers.
    """

    def __init__(
        self,
        split: str = "train",
        seed: int = 0,
        *,
        host: str = DEFAULT_CARLA_HOST,
        port: int = DEFAULT_CARLA_PORT,
        timeout_s: float = 10.0,
        image_size: int = 84,
        frame_stack: int = 3,
        action_repeat: int = DRIVING_ACTION_REPEAT,
        num_vehicles: int = 10,
        limits: EpisodeLimits | None = None,
        distractions: bool = True,
        dynamic: bool = True,
        town: str = "Town04",
        tm_port: int = 8000,
        strict_version: bool = False,
        ego_blueprint: str = "vehicle.tesla.model3",
        min_highway_lanes: int = 3,
        weather_period: int = 250,
    ) -> None:
        check_split(split)
        if num_vehicles < 0:
            raise ValueError(f"need num_vehicles >= 0, got {num_vehicles}")
        check_wrapper_settings(action_repeat, frame_stack)  # before connecting to the server
        self.simulator = CarlaSimulator(
            split,
            seed,
            host=host,
            port=port,
            timeout_s=timeout_s,
            image_size=image_size,
            num_vehicles=num_vehicles,
            limits=limits,
            distractions=distractions,
            dynamic=dynamic,
            town=town,
            tm_port=tm_port,
            strict_version=strict_version,
            ego_blueprint=ego_blueprint,
            min_highway_lanes=min_highway_lanes,
            weather_period=weather_period,
        )
        super().__init__(ActionRepeat(self.simulator, action_repeat), frame_stack)

    def step(self, action: np.ndarray) -> StepResult:
        """Apply ``[steer, throttle_brake]`` for ``action_repeat`` ticks (stops early at an end).

        If another environment took the server during this episode (its ``reset``), no tick runs:
        the episode ends as truncated with ``info["end_reason"] == "interrupted"`` and the
        observation of the last step.
        """
        if self.simulator.interrupted:
            return self.simulator.interrupted_result(self.obs())
        return super().step(action)

    def __enter__(self) -> CarlaDrivingEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CarlaSimulator:
    """The CARLA world of one environment, one synchronous tick at a time (a
    :class:`~sarl.envs.wrappers.Simulator`; :class:`CarlaDrivingEnv` wraps it).

    Args:
        split: ``train`` or ``unseen`` weather keyframes (disjoint).
        seed: seeds spawn points, traffic, colours, the weather sequences and the traffic manager.
        host, port, timeout_s: the server and the timeout of each RPC, s.
        image_size: each camera's side S; frames are ``(S, 5S, 3)``.
        num_vehicles: autopilot cars.
        limits: episode ends (:class:`~.common.EpisodeLimits`).
        distractions: changing weather (``False``: clear noon throughout).
        dynamic: the weather changes during an episode.
        town: the map (Town04's highway loop is the paper's).
        tm_port: the traffic manager's port.
        strict_version: a client/server patch-release mismatch raises instead of warning.
        ego_blueprint: the ego car.
        min_highway_lanes: spawn points need this many driving lanes in their direction.
        weather_period: ticks from one weather keyframe to the next.
    """

    action_dim = 2

    def __init__(
        self,
        split: str = "train",
        seed: int = 0,
        *,
        host: str = DEFAULT_CARLA_HOST,
        port: int = DEFAULT_CARLA_PORT,
        timeout_s: float = 10.0,
        image_size: int = 84,
        num_vehicles: int = 10,
        limits: EpisodeLimits | None = None,
        distractions: bool = True,
        dynamic: bool = True,
        town: str = "Town04",
        tm_port: int = 8000,
        strict_version: bool = False,
        ego_blueprint: str = "vehicle.tesla.model3",
        min_highway_lanes: int = 3,
        weather_period: int = 250,
    ) -> None:
        self.split = check_split(split)
        if num_vehicles < 0:
            raise ValueError(f"need num_vehicles >= 0, got {num_vehicles}")
        self.image_size, self.num_vehicles = image_size, num_vehicles
        self.frame_shape = (image_size, 5 * image_size, 3)
        self.limits = limits or EpisodeLimits()
        self.timeout_s, self.tm_port, self.ego_blueprint = timeout_s, tm_port, ego_blueprint
        self._key = (host, int(port))
        self._rng = np.random.default_rng(seed)
        if distractions:
            self._weather = WeatherSchedule(split, self._rng, period=weather_period, dynamic=dynamic)
        else:
            self._weather = WeatherSchedule(
                split, self._rng, dynamic=False, keyframes={"static": STATIC_WEATHER}
            )
        self._dynamic_weather = distractions and dynamic
        self._collisions = CollisionAccumulator()
        self._ego: Any = None
        self._cameras: list[Any] = []
        self._queues: list[queue.Queue] = []
        self._sensors: list[Any] = []
        self._npcs: list[int] = []
        self._done = True
        self._interrupted = False
        self._closed = False
        self._frame = 0

        self.carla = import_carla()
        self.client, self.server_version = connect(host, port, timeout_s, strict_version)
        record = _SERVERS.setdefault(self._key, {"users": 0, "active": None, "settings": None})
        record["users"] += 1
        self._record = record
        try:
            self._setup_world(town, seed, min_highway_lanes)
        except BaseException:
            self.close()
            raise

    # -- set-up ----------------------------------------------------------------------------------

    def _setup_world(self, town: str, seed: int, min_lanes: int) -> None:
        carla, client = self.carla, self.client
        world = client.get_world()
        if world.get_map().name.split("/")[-1] != town:
            client.set_timeout(max(self.timeout_s, 120.0))  # loading a town takes tens of seconds
            world = client.load_world(town)
            client.set_timeout(self.timeout_s)
        self.world = world
        if self._record["settings"] is None:  # the first user keeps the settings to restore
            self._record["settings"] = world.get_settings()
        settings = world.get_settings()
        settings.synchronous_mode = True
        settings.fixed_delta_seconds = SIM_DT
        world.apply_settings(settings)
        self.tm = client.get_trafficmanager(self.tm_port)
        self.tm.set_synchronous_mode(True)  # else the autopilot runs on its own clock
        self.tm.set_random_device_seed(int(seed))
        self.tm.set_global_distance_to_leading_vehicle(2.5)
        world.tick(self.timeout_s)
        self.map = world.get_map()
        spawns = []
        for tf in self.map.get_spawn_points():
            wp = self.map.get_waypoint(tf.location, project_to_road=True, lane_type=carla.LaneType.Driving)
            if wp is not None and not wp.is_junction and same_direction_driving_lanes(wp, carla) >= min_lanes:
                spawns.append(tf)
        if not spawns:
            raise SetupError(
                f"no highway spawn points in {town}: none lies on a road with >= {min_lanes} driving "
                f"lanes in one direction (lower min_highway_lanes, or use Town04)"
            )
        self._spawns = spawns
        self._spawn_xy = np.array([[tf.location.x, tf.location.y] for tf in spawns])
        lib = world.get_blueprint_library()
        self._npc_blueprints = [
            bp
            for bp in lib.filter("vehicle.*")
            if bp.has_attribute("number_of_wheels") and bp.get_attribute("number_of_wheels").as_int() == 4
        ]

    def _spawn_episode(self) -> None:
        carla, world, lib = self.carla, self.world, self.world.get_blueprint_library()
        try:
            ego_bp = lib.find(self.ego_blueprint)
        except IndexError:
            raise ValueError(f"no vehicle blueprint {self.ego_blueprint!r} on this CARLA server") from None
        ego_bp.set_attribute("role_name", "hero")
        for i in self._rng.permutation(len(self._spawns)):
            self._ego = world.try_spawn_actor(ego_bp, self._spawns[int(i)])
            if self._ego is not None:
                ego_index = int(i)
                break
        else:
            raise RuntimeError("could not spawn the ego car at any highway spawn point (all occupied?)")
        # Cameras 10 cm above the roof, at the car's centre.
        roof = self._ego.bounding_box.location.z + self._ego.bounding_box.extent.z + 0.1
        cam_bp = lib.find("sensor.camera.rgb")
        cam_bp.set_attribute("image_size_x", str(self.image_size))
        cam_bp.set_attribute("image_size_y", str(self.image_size))
        cam_bp.set_attribute("fov", str(CAMERA_FOV_DEG))
        self._queues = []
        self._cameras = []
        for yaw in CAMERA_YAWS_DEG:
            tf = carla.Transform(
                carla.Location(x=0.0, z=roof), carla.Rotation(pitch=CAMERA_PITCH_DEG, yaw=yaw)
            )
            cam = world.spawn_actor(cam_bp, tf, attach_to=self._ego)
            q: queue.Queue = queue.Queue()
            cam.listen(q.put)
            self._cameras.append(cam)
            self._queues.append(q)
        col = world.spawn_actor(lib.find("sensor.other.collision"), carla.Transform(), attach_to=self._ego)
        acc = self._collisions
        col.listen(lambda e: acc.add(e.frame, (e.normal_impulse.x, e.normal_impulse.y, e.normal_impulse.z)))
        self._sensors = [*self._cameras, col]
        # Traffic: autopilot cars at spawn points on the ego's stretch of highway.
        xy = self._spawn_xy
        others = [i for i in range(len(self._spawns)) if i != ego_index]
        picks = pick_npc_spawns(xy[ego_index], xy[others], self.num_vehicles, self._rng)
        SpawnActor, SetAutopilot, FutureActor = (
            carla.command.SpawnActor,
            carla.command.SetAutopilot,
            carla.command.FutureActor,
        )
        batch = []
        for j in picks:
            bp = self._npc_blueprints[int(self._rng.integers(len(self._npc_blueprints)))]
            if bp.has_attribute("color"):
                values = bp.get_attribute("color").recommended_values
                bp.set_attribute("color", values[int(self._rng.integers(len(values)))])
            bp.set_attribute("role_name", "autopilot")
            batch.append(
                SpawnActor(bp, self._spawns[others[j]]).then(SetAutopilot(FutureActor, True, self.tm_port))
            )
        self._npcs = [r.actor_id for r in self.client.apply_batch_sync(batch, True) if not r.error]

    def _destroy_episode(self) -> None:
        """Destroy this environment's actors (sensors first, so no callback sees a dead parent)."""
        for s in self._sensors:
            try:
                s.stop()
            except RuntimeError:
                pass
        ids = (
            [s.id for s in self._sensors]
            + list(self._npcs)
            + ([self._ego.id] if self._ego is not None else [])
        )
        if ids:
            try:
                self.client.apply_batch_sync([self.carla.command.DestroyActor(i) for i in ids], True)
            except RuntimeError as e:
                warnings.warn(f"CARLA: destroying actors failed: {e}", RuntimeWarning, stacklevel=2)
        self._sensors, self._cameras, self._queues, self._npcs, self._ego = [], [], [], [], None
        self._collisions.clear()

    def _suspend(self) -> None:
        """Another environment takes the server: drop our actors; our next step ends the episode."""
        self._destroy_episode()
        if not self._done:
            self._interrupted = True

    @property
    def interrupted(self) -> bool:
        """Another environment took the server during this environment's episode."""
        return self._interrupted

    # -- Simulator (sarl.envs.wrappers) ---------------------------------------------------------

    def reset(self) -> np.ndarray:
        """New episode: respawn ego, cameras and traffic; new weather sequence. ``(S, 5S, 3)`` uint8."""
        if self._closed:
            raise RuntimeError("reset() on a closed CarlaDrivingEnv")
        active = self._record["active"]() if self._record["active"] is not None else None
        if active is not None and active is not self:
            active._suspend()
        self._record["active"] = weakref.ref(self)
        self._destroy_episode()
        self._spawn_episode()
        self._weather.new_episode()
        self.world.set_weather(to_carla_weather(self._weather.at(0), self.carla))
        frame = 0
        for _ in range(2):  # let the sensors come up and the cars settle on the road
            frame = self.world.tick(self.timeout_s)
        self._collisions.pop_until(frame)  # contacts while settling are not the agent's
        self._steps, self._stuck = 0, 0
        self._log = DrivingLog()
        self._done, self._interrupted = False, False
        self._frame = frame
        return self.render()

    def begin_step(self, action: np.ndarray) -> tuple[Control, Any]:
        """Decode ``[steer, throttle_brake]``: ``(control, carla.VehicleControl)`` for every tick."""
        if self._done and not self._interrupted:
            raise RuntimeError("step() on a finished episode: call reset() first")
        control = decode_action(action)
        self._totals = StepTotals()
        self._end = EndCheck(False, False, None)
        return control, to_vehicle_control(control, self.carla)

    def sim_step(self, command: tuple[Control, Any]) -> SimStep:
        """One synchronous tick with the command (and this tick's weather): reward, episode end."""
        carla = self.carla
        control, vc = command
        self._ego.apply_control(vc)
        if self._dynamic_weather:
            self.world.set_weather(to_carla_weather(self._weather.at(self._steps), carla))
        frame = self.world.tick(self.timeout_s)
        self._frame = frame
        self._steps += 1
        impulse = self._collisions.pop_until(frame)
        v = self._ego.get_velocity()
        loc = self._ego.get_location()
        lane = self.map.get_waypoint(loc, project_to_road=True, lane_type=carla.LaneType.Driving)
        # u_highway: the nearest driving lane's direction (the car's own heading if none is near).
        fwd = (lane.transform if lane is not None else self._ego.get_transform()).get_forward_vector()
        on_lane = self.map.get_waypoint(loc, project_to_road=False, lane_type=carla.LaneType.Driving)
        terms = reward_terms((v.x, v.y), (fwd.x, fwd.y), impulse, control.steer)
        self._log.append(terms, control, impulse)
        self._totals.add(terms, impulse)
        self._speed = math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)
        self._stuck = update_stuck(self._stuck, self._speed, self.limits)
        end = episode_end(self._steps, impulse, on_lane is None, self._stuck, self.limits)
        self._end = end
        if end.done:
            self._done = True
        return SimStep(terms.reward, end.terminated, end.truncated)

    def end_step(self) -> tuple[np.ndarray, dict[str, Any]]:
        """The cameras' images of the last tick and the step's info (episode metrics at an end)."""
        frame = self.render()
        end = self._end
        info: dict[str, Any] = {
            "backend": BACKEND_NAME,
            "speed": self._speed,
            "collision_impulse": self._totals.impulse,
            "reward_terms": self._totals.terms,
            "sim_steps": self._steps,
            "frame": self._frame,
            "weather": self._weather.label(self._steps),
            "end_reason": end.reason,
        }
        return frame, add_episode_metrics(info, end, self._log)

    def render(self) -> np.ndarray:
        """The five cameras' images of the last tick, stitched: ``(S, 5S, 3)`` uint8."""
        return self._images(self._frame)

    def interrupted_result(self, obs: np.ndarray) -> StepResult:
        """The step that ends an interrupted episode (no tick): truncated, reward 0, ``obs`` (the
        last observation), ``info["end_reason"] == "interrupted"`` and the metrics so far."""
        self._done, self._interrupted = True, False
        info: dict[str, Any] = {
            "backend": BACKEND_NAME,
            "end_reason": "interrupted",
            "sim_steps": self._steps,
        }
        if len(self._log):
            m = driving_metrics(self._log, None)
            info["episode_metrics"] = m.episode_metrics()
            info["episode_reward"] = m.episode_reward
        return StepResult(obs=obs, reward=0.0, terminated=False, truncated=True, info=info)

    def _images(self, frame: int) -> np.ndarray:
        """The five cameras' images of ``frame``, stitched: ``(S, 5S, 3)`` uint8."""
        views = []
        deadline = time.monotonic() + self.timeout_s
        for k, q in enumerate(self._queues):
            while True:
                left = deadline - time.monotonic()
                try:
                    img = q.get(timeout=max(left, 0.01))
                except queue.Empty:
                    raise SetupError(
                        f"camera {k} (yaw {CAMERA_YAWS_DEG[k]}) sent no image for frame {frame} within "
                        f"{self.timeout_s:g}s"
                    ) from None
                if img.frame >= frame:  # older frames were rendered during the action repeat
                    break
            views.append(carla_image_to_rgb(img.raw_data, img.height, img.width))
        return stitch_views(np.stack(views))

    def close(self) -> None:
        """Destroy our actors; the last environment on a server restores its original settings."""
        if self._closed:
            return
        self._closed = True
        try:
            if getattr(self, "client", None) is not None:
                self._destroy_episode()
        finally:
            record = getattr(self, "_record", None)
            if record is not None:
                record["users"] -= 1
                if record["active"] is not None and record["active"]() is self:
                    record["active"] = None
                if record["users"] <= 0:
                    try:
                        if getattr(self, "tm", None) is not None:
                            self.tm.set_synchronous_mode(False)
                        if record["settings"] is not None and getattr(self, "world", None) is not None:
                            self.world.apply_settings(record["settings"])  # back to asynchronous mode
                    except RuntimeError as e:
                        warnings.warn(f"CARLA: restoring settings failed: {e}", RuntimeWarning, stacklevel=2)
                    _SERVERS.pop(self._key, None)

    def __enter__(self) -> CarlaSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
