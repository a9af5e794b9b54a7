"""The CARLA adapter without a server (version checks, the no-server error, conversions into the
real ``carla`` client's types, sensor bookkeeping), and against a real server when one is given.

The integration test runs only with ``CARLA_HOST`` set (and ``CARLA_PORT``, default 2000), e.g.
``CARLA_HOST=127.0.0.1 OMP_NUM_THREADS=1 .venv/bin/pytest tests/envs/test_carla.py -m carla``.
"""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

from sarl.config import DrivingEnvConfig
from sarl.envs.driving import make_driving_env
from sarl.envs.driving.carla_support import (
    CARLA_VERSION,
    CollisionAccumulator,
    carla_image_to_rgb,
    check_carla_versions,
    no_server_message,
    parse_carla_version,
    pick_npc_spawns,
)
from sarl.envs.driving.common import Control
from sarl.envs.driving.weather import Weather

carla = pytest.importorskip("carla", reason="needs the carla extra (carla==0.9.16 client)")
from sarl.envs.driving import carla_env  # noqa: E402


def _unused_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------------------------
# version checks
# --------------------------------------------------------------------------------------------


def test_parse_versions() -> None:
    assert parse_carla_version("0.9.16") == (0, 9, 16)
    assert parse_carla_version("0.9.16-dirty") == (0, 9, 16)
    assert parse_carla_version("0.9.14-3-g1a2b3c") == (0, 9, 14)
    assert parse_carla_version("0.10") == (0, 10, 0)
    with pytest.raises(ValueError, match="version"):
        parse_carla_version("unknown")


def test_version_check_logic() -> None:
    assert check_carla_versions("0.9.16", "0.9.16") is None
    assert check_carla_versions("0.9.16", "0.9.16-dirty") is None  # a local build of the same release
    with pytest.warns(UserWarning, match="differ"):
        msg = check_carla_versions("0.9.16", "0.9.15")
    assert msg is not None and "pip install carla==0.9.15" in msg
    with pytest.raises(RuntimeError, match="differ"):
        check_carla_versions("0.9.16", "0.9.15", strict=True)
    with pytest.raises(RuntimeError, match="0.10.0"):
        check_carla_versions("0.9.16", "0.10.0")  # another minor release: never compatible


def test_real_client_version_is_the_pinned_one() -> None:
    client = carla.Client("127.0.0.1", _unused_port())
    assert parse_carla_version(client.get_client_version()) == parse_carla_version(CARLA_VERSION)


# --------------------------------------------------------------------------------------------
# no server
# --------------------------------------------------------------------------------------------


def test_no_server_message() -> None:
    msg = no_server_message("10.0.0.5", 2000, 2.0)
    assert "no CARLA server answered at 10.0.0.5:2000 within 2s" in msg
    assert "./CarlaUE4.sh -RenderOffScreen" in msg and "0.9.16" in msg and "CARLA_HOST" in msg


def test_connect_without_server_raises_clear_error() -> None:
    port = _unused_port()
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match=f"no CARLA server answered at 127.0.0.1:{port} within 1s"):
        carla_env.connect("127.0.0.1", port, timeout_s=1.0)
    assert time.monotonic() - t0 < 10.0


def test_make_driving_env_carla_backend_without_server(monkeypatch: pytest.MonkeyPatch) -> None:
    port = _unused_port()
    monkeypatch.setenv("SARL_DRIVING_BACKEND", "carla")
    monkeypatch.setenv("CARLA_HOST", "127.0.0.1")
    monkeypatch.setenv("CARLA_PORT", str(port))
    monkeypatch.setenv("SARL_CARLA_TIMEOUT", "1")
    with pytest.raises(RuntimeError, match="CarlaUE4.sh -RenderOffScreen"):
        make_driving_env(DrivingEnvConfig(), "train", 0)


def test_address_from_environment() -> None:
    carla = DrivingEnvConfig(backend="carla")
    assert (carla.resolved({}).carla_host, carla.resolved({}).carla_port) == ("127.0.0.1", 2000)
    given = carla.resolved({"CARLA_HOST": "sim.local", "CARLA_PORT": "3000"})
    assert (given.carla_host, given.carla_port) == ("sim.local", 3000)


# --------------------------------------------------------------------------------------------
# conversions into the real client's types, sensor bookkeeping
# --------------------------------------------------------------------------------------------


def test_weather_into_carla_weather_parameters() -> None:
    w = Weather(
        cloudiness=40,
        precipitation=30,
        precipitation_deposits=20,
        wind_intensity=10,
        sun_azimuth_angle=123,
        sun_altitude_angle=-5,
        fog_density=15,
        fog_distance=7,
        wetness=60,
    )
    cw = carla_env.to_carla_weather(w, carla)
    assert isinstance(cw, carla.WeatherParameters)
    for name in (
        "cloudiness",
        "precipitation",
        "precipitation_deposits",
        "wind_intensity",
        "sun_azimuth_angle",
        "sun_altitude_angle",
        "fog_density",
        "fog_distance",
        "wetness",
    ):
        assert getattr(cw, name) == pytest.approx(getattr(w, name)), name


def test_control_into_vehicle_control() -> None:
    vc = carla_env.to_vehicle_control(Control(steer=-0.25, throttle=0.0, brake=0.5), carla)
    assert isinstance(vc, carla.VehicleControl)
    assert (vc.steer, vc.throttle, vc.brake) == pytest.approx((-0.25, 0.0, 0.5))


def test_camera_buffer_bgra_to_rgb() -> None:
    h, w = 2, 3
    bgra = np.zeros((h, w, 4), np.uint8)
    bgra[..., 0], bgra[..., 1], bgra[..., 2], bgra[..., 3] = 10, 20, 30, 255  # B, G, R, A
    bgra[1, 2] = (1, 2, 3, 255)
    rgb = carla_image_to_rgb(bgra.tobytes(), h, w)
    assert rgb.shape == (h, w, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0].tolist() == [30, 20, 10] and rgb[1, 2].tolist() == [3, 2, 1]
    with pytest.raises(ValueError, match="bytes"):
        carla_image_to_rgb(b"\x00" * 10, h, w)


def test_collision_accumulator() -> None:
    acc = CollisionAccumulator()
    acc.add(5, (3.0, 4.0, 0.0))  # |J| = 5
    acc.add(5, (0.0, 0.0, 2.0))
    acc.add(7, (1.0, 0.0, 0.0))
    assert acc.pop_until(6) == pytest.approx(7.0)
    assert acc.pop_until(6) == 0.0  # counted once
    acc.add(6, (0.0, 2.0, 0.0))  # arrived a tick late: still counted at the next pop
    assert acc.pop_until(7) == pytest.approx(3.0)


def test_pick_npc_spawns() -> None:
    ego = (0.0, 0.0)
    pts = [(5.0, 0.0), (20.0, 0.0), (50.0, 0.0), (100.0, 0.0), (1000.0, 0.0), (0.0, 30.0)]
    rng = np.random.default_rng(0)
    picks = pick_npc_spawns(ego, pts, 3, rng)
    assert len(picks) == 3 and set(picks) <= {1, 2, 3, 5}  # not on the ego, not 1 km away
    assert pick_npc_spawns(ego, pts, 0, rng) == []
    assert pick_npc_spawns(ego, pts, 5, rng) == [1, 2, 3, 4, 5]  # too few near: nearest first


# --------------------------------------------------------------------------------------------
# a real server
# --------------------------------------------------------------------------------------------


@pytest.mark.carla
@pytest.mark.skipif(
    not os.environ.get("CARLA_HOST"), reason="set CARLA_HOST (and CARLA_PORT) to a CARLA 0.9.16 server"
)
def test_carla_integration_few_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SARL_DRIVING_BACKEND", "carla")
    monkeypatch.setenv("SARL_CARLA_TIMEOUT", os.environ.get("SARL_CARLA_TIMEOUT", "30"))
    env = make_driving_env(DrivingEnvConfig(), "train", 0)
    try:
        obs = env.reset()
        assert obs.shape == (9, 84, 420) and obs.dtype == np.uint8
        assert obs.std() > 0, "the cameras sent blank images"
        for _ in range(3):
            r = env.step(np.array([0.0, 0.5], np.float32))
            assert r.obs.shape == (9, 84, 420) and r.obs.dtype == np.uint8
            assert r.info["backend"] == "carla" and np.isfinite(r.reward)
            if r.done:
                assert set(r.info["episode_metrics"]) == {
                    "distance",
                    "reached_horizon",
                    "mean_abs_steer",
                    "mean_brake",
                    "crash_intensity",
                }
                break
        assert env.world.get_settings().synchronous_mode
    finally:
        env.close()
    assert not env.world.get_settings().synchronous_mode  # async settings restored
