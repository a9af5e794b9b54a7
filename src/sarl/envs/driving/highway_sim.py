"""The stand-in's road simulation on highway-env: the ring highway, its traffic, the ego's pedals.

Part of the embedded driving stand-in (:mod:`sarl.envs.driving.highway`; NOT CARLA, see
docs/driving.md). What is simulated:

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
  obstacle: ``m_e |v_e|``), at the step the contact begins (:func:`crash_impulse`,
  :func:`~.common.contact_impulse`).
* Off road: the car's centre leaves every lane (highway-env ``on_road``); the drawn gravel
  shoulder beyond the edge line is already off road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from highway_env import utils as he_utils
from highway_env.envs.common.action import ContinuousAction
from highway_env.envs.racetrack_env import RacetrackEnvOval
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from .common import SIM_DT, Control, contact_impulse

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


class RingSim(RacetrackEnvOval):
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
# What the reward and the episode ends read from the simulation
# --------------------------------------------------------------------------------------------


def ego_velocity(ego: Vehicle) -> np.ndarray:
    """Velocity of the bicycle model's centre (heading + slip angle), m/s."""
    beta = math.atan(0.5 * math.tan(ego.action["steering"]))
    return ego.speed * np.array([math.cos(ego.heading + beta), math.sin(ego.heading + beta)])


def lane_direction(ego: Vehicle) -> np.ndarray:
    """Unit direction of the lane the ego is closest to, at its position."""
    longitudinal, _ = ego.lane.local_coordinates(ego.position)
    h = ego.lane.heading_at(longitudinal)
    return np.array([math.cos(h), math.sin(h)])


def crash_impulse(ego: Vehicle, road: Road) -> float:
    """Derived impulse (N s) of the contact the ego is in (call it at the step ``crashed`` is set).

    highway-env sets ``crashed`` (for good) when two boxes overlap, and the cars' velocities at
    that step are still the pre-contact ones (they start braking on the next step).
    """
    v_e = ego_velocity(ego)
    poly = ego.polygon()
    zero = np.zeros(2)
    others = [o for o in (*road.vehicles, *road.objects) if o is not ego]
    touching = [o for o in others if he_utils.are_polygons_intersecting(poly, o.polygon(), zero, zero)[0]]
    if not touching and others:  # pushed apart already by highway-env's impact: take the nearest
        touching = [min(others, key=lambda o: float(np.linalg.norm(o.position - ego.position)))]
    total = 0.0
    for o in touching:
        static = isinstance(o, Obstacle) or not hasattr(o, "speed")
        v_o = np.zeros(2) if static else np.asarray(o.velocity, dtype=np.float64)
        total += contact_impulse(v_e, v_o, VEHICLE_MASS, None if static else VEHICLE_MASS)
    return total
