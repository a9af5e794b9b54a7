"""Driving: the pure pieces (reward, stitching, metrics, episode ends, weather) on hand-made data,
and the embedded highway-env stand-in end to end (shapes, crash, off road, horizon, stuck).

The stand-in tests render its cameras (pygame raster, numpy ray casting) and are marked
``rendering``; frame stacking and the action repeat they share with DMC are tested in
tests/envs/test_wrappers.py.

Run: OMP_NUM_THREADS=1 .venv/bin/pytest tests/envs/test_driving.py  (a few seconds on 2 cores)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import rollout
from sarl.config import DMCEnvConfig, DrivingEnvConfig
from sarl.envs.base import PixelEnv, StepResult
from sarl.envs.driving import make_driving_env
from sarl.envs.driving.common import (
    CAMERA_YAWS_DEG,
    EPISODE_METRIC_KEYS,
    Control,
    DrivingLog,
    EpisodeLimits,
    RewardTerms,
    contact_impulse,
    decode_action,
    driving_metrics,
    driving_reward,
    episode_end,
    highway_progress,
    reward_terms,
    stitch_views,
    update_stuck,
)
from sarl.envs.driving.weather import (
    TRAIN_SUN_ALTITUDE,
    TRAIN_WEATHERS,
    UNSEEN_SUN_ALTITUDE,
    UNSEEN_WEATHERS,
    Weather,
    WeatherSchedule,
    interpolate_weather,
)
from sarl.envs.wrappers import ActionRepeat, FrameStack


@pytest.fixture(autouse=True)
def _standin_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests are about the stand-in and the shared logic, whatever the caller's shell says."""
    for var in ("SARL_DRIVING_BACKEND", "SARL_DRIVING_HORIZON"):
        monkeypatch.delenv(var, raising=False)


# --------------------------------------------------------------------------------------------
# reward
# --------------------------------------------------------------------------------------------


def test_reward_hand_computed() -> None:
    # 10 m/s straight along the highway for 0.05 s: 0.5 m, nothing else.
    assert driving_reward((10.0, 0.0), (1.0, 0.0), 0.0, 0.0) == pytest.approx(0.5)
    # v = (3, 4), u = (0.6, 0.8): v.u = 1.8 + 3.2 = 5 m/s -> 0.25 m; impulse 2000 N s -> 0.2;
    # |steer| 0.3 -> 0.3. r = 0.25 - 0.2 - 0.3 = -0.25.
    assert driving_reward((3.0, 4.0), (0.6, 0.8), 2000.0, -0.3) == pytest.approx(-0.25)
    t = reward_terms((3.0, 4.0), (0.6, 0.8), 2000.0, -0.3)
    assert (t.progress, t.impulse_penalty, t.steer_penalty) == pytest.approx((0.25, 0.2, 0.3))
    # u is normalised: (2, 0) is the same direction as (1, 0).
    assert driving_reward((10.0, 0.0), (2.0, 0.0), 0.0, 0.0) == pytest.approx(0.5)
    # Across the highway: no progress; against it: negative progress.
    assert highway_progress((0.0, 7.0), (1.0, 0.0)) == pytest.approx(0.0)
    assert highway_progress((-4.0, 0.0), (1.0, 0.0)) == pytest.approx(-0.2)
    # 3-D vectors as CARLA gives them: v = (0, -5, 1), u = (0, -1, 0) -> 5 m/s -> 0.25 m.
    assert driving_reward((0.0, -5.0, 1.0), (0.0, -1.0, 0.0), 500.0, 0.1) == pytest.approx(0.25 - 0.05 - 0.1)


def test_reward_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="highway_dir"):
        driving_reward((1.0, 0.0), (0.0, 0.0), 0.0, 0.0)
    with pytest.raises(ValueError, match="collision_impulse"):
        driving_reward((1.0, 0.0), (1.0, 0.0), -1.0, 0.0)
    with pytest.raises(ValueError, match="steer"):
        driving_reward((1.0, 0.0), (1.0, 0.0), 0.0, 1.5)
    with pytest.raises(ValueError, match="shape|\\(2,\\)"):
        driving_reward((1.0, 0.0, 0.0), (1.0, 0.0), 0.0, 0.0)


def test_decode_action() -> None:
    assert decode_action(np.array([0.5, 0.3], np.float32)) == Control(0.5, pytest.approx(0.3), 0.0)
    c = decode_action([-0.2, -0.7])
    assert (c.steer, c.throttle, c.brake) == pytest.approx((-0.2, 0.0, 0.7))
    assert decode_action([2.0, -3.0]) == Control(1.0, 0.0, 1.0)  # clipped to [-1, 1]
    with pytest.raises(ValueError, match="shape"):
        decode_action([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="finite"):
        decode_action([np.nan, 0.0])


def test_contact_impulse() -> None:
    # Two 1500 kg cars, 10 m/s closing speed: reduced mass 750 kg -> 7500 N s.
    assert contact_impulse((10.0, 0.0), (0.0, 0.0), 1500.0, 1500.0) == pytest.approx(7500.0)
    # Into a static obstacle: the ego's full momentum.
    assert contact_impulse((10.0, 0.0), (0.0, 0.0), 1500.0, None) == pytest.approx(15000.0)
    # Same velocity: no impulse.
    assert contact_impulse((5.0, 5.0), (5.0, 5.0), 1500.0, 1500.0) == 0.0


# --------------------------------------------------------------------------------------------
# cameras
# --------------------------------------------------------------------------------------------


def test_stitching_order_and_shape() -> None:
    h, w = 6, 7
    views = np.stack([np.full((h, w, 3), k, np.uint8) for k in range(len(CAMERA_YAWS_DEG))])
    pano = stitch_views(views)
    assert pano.shape == (h, 5 * w, 3) and pano.dtype == np.uint8
    for k in range(5):
        assert np.all(pano[:, k * w : (k + 1) * w] == k), f"column block {k} is not view {k}"
    assert np.array_equal(stitch_views(list(views)), pano)
    with pytest.raises(ValueError, match="5 views"):
        stitch_views(views[:4])
    with pytest.raises(ValueError, match="uint8"):
        stitch_views(views.astype(np.float32))


# --------------------------------------------------------------------------------------------
# episode ends and metrics
# --------------------------------------------------------------------------------------------


def test_episode_end_rules() -> None:
    lim = EpisodeLimits(horizon=10, stuck_steps=3, stuck_speed=1.0)
    assert not episode_end(5, 0.0, False, 0, lim).done
    e = episode_end(5, 12.0, False, 0, lim)
    assert (e.terminated, e.truncated, e.reason) == (True, False, "crash")
    e = episode_end(5, 0.0, True, 0, lim)
    assert (e.terminated, e.truncated, e.reason) == (True, False, "off_road")
    e = episode_end(5, 0.0, False, 3, lim)
    assert (e.terminated, e.truncated, e.reason) == (False, True, "stuck")
    e = episode_end(10, 0.0, False, 0, lim)
    assert (e.terminated, e.truncated, e.reason) == (False, True, "horizon")
    # Precedence: a crash at the last step is a crash, not a success.
    assert episode_end(10, 1.0, True, 3, lim).reason == "crash"
    assert episode_end(10, 0.0, True, 3, lim).reason == "off_road"
    # The simulator's own contact flag overrides the impulse test (highway-env).
    assert episode_end(5, 0.0, False, 0, lim, crashed=True).reason == "crash"
    assert not episode_end(5, 99.0, False, 0, lim, crashed=False).done
    # A threshold: light touches below it are not crashes.
    assert not episode_end(5, 50.0, False, 0, EpisodeLimits(crash_impulse=100.0)).done
    assert update_stuck(2, 0.5, lim) == 3 and update_stuck(2, 1.5, lim) == 0
    assert EpisodeLimits().horizon == 1000
    with pytest.raises(ValueError):
        EpisodeLimits(horizon=0)


def test_metrics_on_hand_made_log() -> None:
    log = DrivingLog()
    rows = [  # progress (m), steer, brake, impulse (N s)
        (0.5, 0.1, 0.0, 0.0),
        (0.5, -0.2, 0.5, 0.0),
        (0.4, 0.0, 0.0, 3000.0),
        (-0.1, 0.3, 0.0, 0.0),
    ]
    for prog, steer, brake, imp in rows:
        terms = RewardTerms(progress=prog, impulse_penalty=1e-4 * imp, steer_penalty=abs(steer))
        log.append(terms, Control(steer, 0.0, brake), imp)
    m = driving_metrics(log, "horizon")
    assert m.distance == pytest.approx(1.3)
    assert m.episode_reward == pytest.approx(1.3 - 0.3 - 0.6)
    assert m.mean_abs_steer == pytest.approx(0.15)
    assert m.mean_brake == pytest.approx(0.125)
    assert m.crash_intensity == pytest.approx(3000.0)
    assert m.reached_horizon is True and m.steps == 4
    d = m.episode_metrics()
    assert tuple(d) == EPISODE_METRIC_KEYS
    assert set(d) == {"distance", "reached_horizon", "mean_abs_steer", "mean_brake", "crash_intensity"}
    assert driving_metrics(log, "crash").reached_horizon is False
    with pytest.raises(ValueError):
        driving_metrics(DrivingLog(), None)


# --------------------------------------------------------------------------------------------
# weather
# --------------------------------------------------------------------------------------------


def test_weather_interpolation() -> None:
    a = Weather(cloudiness=0, sun_azimuth_angle=350, sun_altitude_angle=60)
    b = Weather(cloudiness=100, sun_azimuth_angle=10, sun_altitude_angle=40)
    mid = interpolate_weather(a, b, 0.5)
    assert mid.cloudiness == pytest.approx(50)
    assert mid.sun_altitude_angle == pytest.approx(50)
    assert mid.sun_azimuth_angle % 360 == pytest.approx(0.0, abs=1e-9)  # the short way round
    assert interpolate_weather(a, b, 0.0) == a
    assert interpolate_weather(a, b, 1.0).cloudiness == pytest.approx(100)


def test_weather_schedule_changes_and_splits_are_disjoint() -> None:
    assert not set(TRAIN_WEATHERS) & set(UNSEEN_WEATHERS)
    for split, (lo, hi) in (("train", TRAIN_SUN_ALTITUDE), ("unseen", UNSEEN_SUN_ALTITUDE)):
        sched = WeatherSchedule(split, np.random.default_rng(0), period=50)
        for _ in range(5):
            sched.new_episode()
            alts = [sched.at(t).sun_altitude_angle for t in range(0, 1000, 7)]
            assert lo <= min(alts) and max(alts) <= hi, split
        assert len({sched.at(t) for t in range(0, 400, 25)}) > 3  # it moves during an episode
    assert TRAIN_SUN_ALTITUDE[0] > UNSEEN_SUN_ALTITUDE[1]
    frozen = WeatherSchedule("train", np.random.default_rng(0), dynamic=False)
    assert frozen.at(0) == frozen.at(999)
    a = WeatherSchedule("unseen", np.random.default_rng(5))
    b = WeatherSchedule("unseen", np.random.default_rng(5))
    assert [a.at(t) for t in range(0, 1000, 100)] == [b.at(t) for t in range(0, 1000, 100)]


def test_backend_selection() -> None:
    assert DrivingEnvConfig().resolved({}).backend == "highway"
    assert DrivingEnvConfig().resolved({"SARL_DRIVING_BACKEND": "CARLA"}).backend == "carla"
    with pytest.raises(ValueError, match=r"env.backend='unity' is not valid; valid: \['highway', 'carla'\]"):
        DrivingEnvConfig().resolved({"SARL_DRIVING_BACKEND": "unity"})


# --------------------------------------------------------------------------------------------
# the embedded stand-in
# --------------------------------------------------------------------------------------------

highway = pytest.importorskip("sarl.envs.driving.highway", reason="needs the driving extra (highway-env)")


def _env(**kw) -> highway.HighwayDrivingEnv:
    return highway.HighwayDrivingEnv(kw.pop("split", "train"), kw.pop("seed", 0), **kw)


def _run_to_end(env, action, max_steps: int = 300) -> tuple[list[StepResult], StepResult]:
    results = []
    for _ in range(max_steps):
        r = env.step(np.asarray(action, np.float32))
        results.append(r)
        if r.done:
            return results, r
    raise AssertionError(f"episode did not end within {max_steps} steps")


@pytest.mark.rendering
def test_make_driving_env_shapes_and_dtypes() -> None:
    env = make_driving_env(DrivingEnvConfig(), "train", 0)
    assert isinstance(env, PixelEnv)
    # The wrappers DMC uses too: FrameStack(ActionRepeat(HighwaySimulator)).
    assert isinstance(env, FrameStack) and isinstance(env.env, ActionRepeat)
    assert isinstance(env.simulator, highway.HighwaySimulator) and env.env.env is env.simulator
    assert env.simulator.frame_shape == (84, 420, 3)
    assert env.obs_shape == (9, 84, 420) and env.action_dim == 2 and env.action_repeat == 4
    obs = env.reset()
    assert obs.shape == (9, 84, 420) and obs.dtype == np.uint8
    assert np.array_equal(obs[0:3], obs[6:9])  # the first frame repeated
    r = env.step(np.array([0.0, 1.0], np.float32))
    assert isinstance(r, StepResult)
    assert r.obs.shape == (9, 84, 420) and r.obs.dtype == np.uint8
    assert isinstance(r.reward, float) and not r.done
    assert r.info["backend"] == "highway-standin" and r.info["sim_steps"] == 4
    assert "episode_metrics" not in r.info
    assert env.limits.horizon == 1000
    env.close()
    small = make_driving_env(DrivingEnvConfig(image_size=32, frame_stack=2, action_repeat=2), "unseen", 1)
    assert small.obs_shape == (6, 32, 160) and small.reset().shape == (6, 32, 160)
    assert small.action_repeat == 2


def test_driving_config_holds_only_driving_settings_and_checks_them_when_built() -> None:
    from sarl.envs.driving.scenery import TRAIN_SCENERIES

    with pytest.raises(TypeError, match="backgrounds"):  # a DMC setting is no field here
        DrivingEnvConfig(backgrounds="davis")  # type: ignore[call-arg]
    with pytest.raises(
        ValueError, match=r"num_train_sceneries=9 is out of range: valid values lie in \[1, 3\]"
    ):
        DrivingEnvConfig(num_train_sceneries=9)
    assert len(TRAIN_SCENERIES) == 3  # (the range's bound)
    with pytest.raises(ValueError, match="env.task='driving' is the driving experiment"):
        DMCEnvConfig(task="driving")
    with pytest.raises(ValueError, match="split 'test' is not valid"):
        make_driving_env(DrivingEnvConfig(), "test", 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs a DrivingEnvConfig, got DMCEnvConfig"):
        make_driving_env(DMCEnvConfig(task="cheetah-run"), "train", 0)  # type: ignore[arg-type]


@pytest.mark.rendering
def test_forced_crash_ends_episode_with_impulse() -> None:
    env = _env(num_vehicles=1)
    env.reset()
    ego, other = env.sim.vehicle, env.sim.road.vehicles[1]
    # Put a stopped car 4 m ahead of the ego (the boxes are 5 m long: they overlap) at 10 m/s.
    ego.speed = 10.0
    other.position = ego.position + 4.0 * ego.direction
    other.heading, other.speed, other.target_speed = ego.heading, 0.0, 0.0
    r = env.step(np.array([0.0, 0.0], np.float32))
    assert r.done and r.terminated and not r.truncated
    assert r.info["end_reason"] == "crash" and r.info["sim_steps"] == 1  # stops at the contact
    m = r.info["episode_metrics"]
    # 750 kg reduced mass x ~10 m/s closing speed.
    assert 7000.0 < m["crash_intensity"] < 7600.0
    assert r.info["collision_impulse"] == pytest.approx(m["crash_intensity"])
    assert r.info["reward_terms"]["impulse_penalty"] == pytest.approx(1e-4 * m["crash_intensity"])
    terms = r.info["reward_terms"]
    assert r.reward == pytest.approx(terms["progress"] - terms["impulse_penalty"] - terms["steer_penalty"])
    assert r.reward < 0  # 0.5 m of progress against 0.75 of impulse penalty
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))


@pytest.mark.rendering
def test_off_road_ends_episode() -> None:
    env = _env(num_vehicles=0)
    env.reset()
    results, last = _run_to_end(env, [1.0, 1.0], max_steps=100)  # full right lock, full throttle
    assert last.terminated and not last.truncated and last.info["end_reason"] == "off_road"
    assert not env.sim.vehicle.on_road
    m = last.info["episode_metrics"]
    assert set(m) == set(EPISODE_METRIC_KEYS)
    assert m["reached_horizon"] is False and m["mean_abs_steer"] == pytest.approx(1.0)
    assert m["crash_intensity"] == 0.0 and m["mean_brake"] == 0.0
    assert all("episode_metrics" not in r.info for r in results[:-1])
    total = sum(r.reward for r in results)
    assert last.info["episode_reward"] == pytest.approx(total)


@pytest.mark.rendering
def test_horizon_end_and_metrics() -> None:
    env = _env(num_vehicles=0, limits=EpisodeLimits(horizon=12))
    env.reset()
    results, last = _run_to_end(env, [0.0, 0.6], max_steps=10)
    assert len(results) == 3  # 12 simulator steps = 3 agent steps of 4
    assert last.truncated and not last.terminated and last.info["end_reason"] == "horizon"
    m = last.info["episode_metrics"]
    assert m["reached_horizon"] is True
    progress = sum(r.info["reward_terms"]["progress"] for r in results)
    assert m["distance"] == pytest.approx(progress) and m["distance"] > 0
    assert m["mean_abs_steer"] == 0.0 and m["mean_brake"] == 0.0 and m["crash_intensity"] == 0.0
    assert last.info["episode_reward"] == pytest.approx(sum(r.reward for r in results))
    # A new episode after the end.
    assert env.reset().shape == env.obs_shape
    assert not env.step(np.array([0.0, 0.6], np.float32)).done


@pytest.mark.rendering
def test_stuck_end_and_brakes_do_not_reverse() -> None:
    env = _env(num_vehicles=0, limits=EpisodeLimits(stuck_steps=8))
    env.reset()
    results, last = _run_to_end(env, [0.0, -1.0], max_steps=10)
    assert last.info["end_reason"] == "stuck" and last.truncated and not last.terminated
    assert last.info["sim_steps"] == 8
    assert last.info["episode_metrics"]["mean_brake"] == pytest.approx(1.0)
    assert env.sim.vehicle.speed == 0.0  # braking from rest stays at rest


def test_pedal_model() -> None:
    full_brake = Control(0.0, 0.0, 1.0)
    assert highway.pedal_acceleration(full_brake, 10.0) == pytest.approx(-8.0 - 0.15)
    assert highway.pedal_acceleration(full_brake, 0.1) == pytest.approx(-2.0)  # stops, no reverse
    assert highway.pedal_acceleration(Control(0.0, 1.0, 0.0), 0.0) == pytest.approx(4.0)
    assert highway.pedal_acceleration(Control(0.0, 1.0, 0.0), highway.V_MAX) == pytest.approx(-0.15)


@pytest.mark.rendering
def test_distraction_splits_and_dynamics() -> None:
    assert not set(highway.TRAIN_SCENERIES) & set(highway.UNSEEN_SCENERIES)
    train = _env(num_vehicles=0)
    seen = []
    for _ in range(3):
        train.reset()
        seen.append(train.step(np.zeros(2, np.float32)).info["scenery"])
    assert seen == ["meadow", "farmland", "meadow"]  # training alternates its two sceneries
    unseen = _env(split="unseen", num_vehicles=0)
    names = set()
    for _ in range(4):
        unseen.reset()
        names.add(unseen.step(np.zeros(2, np.float32)).info["scenery"])
    assert names <= set(highway.UNSEEN_SCENERIES)
    # Standing still, the picture still changes: weather and clouds move (period shortened).
    env = _env(num_vehicles=0, weather_period=8)
    first = env.reset()[-3:]
    r = None
    for _ in range(4):
        r = env.step(np.array([0.0, -1.0], np.float32))
    assert r is not None and (r.obs[-3:] != first).mean() > 0.05  # over 5% of the pixels changed
    # No distractions: frozen weather and a plain scenery, so a parked car sees a still picture.
    plain = _env(num_vehicles=0, distractions=False)
    a = plain.reset()[-3:]
    b = plain.step(np.array([0.0, -1.0], np.float32)).obs[-3:]
    assert np.array_equal(a, b)


@pytest.mark.rendering
def test_same_seed_same_episode() -> None:
    acts = [np.array([math.sin(i / 3) * 0.2, 0.8], np.float32) for i in range(5)]
    runs = []
    for _ in range(2):
        obs, rewards, _ = rollout(_env(seed=11, num_vehicles=4), acts)
        runs.append((obs, rewards))
    assert len(runs[0][1]) == len(acts)
    assert runs[0][1] == runs[1][1]
    assert all(np.array_equal(x, y) for x, y in zip(runs[0][0], runs[1][0], strict=True))


@pytest.mark.rendering
def test_lane_keeping_driver_makes_progress() -> None:
    """A scripted driver on the simulator state keeps the road: the task's scale is sane."""
    env = _env(num_vehicles=0, limits=EpisodeLimits(horizon=200))
    env.reset()
    while True:
        r = env.step(highway.lane_keeping_action(env))
        if r.done:
            break
    m = r.info["episode_metrics"]
    assert r.info["end_reason"] == "horizon" and m["reached_horizon"]
    assert m["distance"] > 80.0  # 10 s from rest towards 15 m/s


@pytest.mark.rendering
def test_cameras_see_a_car_in_the_right_view() -> None:
    """A car placed at each camera's bearing shows up in that camera's column block (and the sky
    is at the top): rays, stitching order and the car transform agree."""
    env = _env(num_vehicles=1, distractions=False)
    env.reset()
    ego, other = env.sim.vehicle, env.sim.road.vehicles[1]
    far = ego.position + 500.0
    other.position = far.copy()
    empty = env.render().astype(int)
    w = env.image_size
    assert empty[0, :, 2].mean() > empty[0, :, 0].mean() + 20  # top row: blue sky
    for k, yaw in enumerate(CAMERA_YAWS_DEG):
        a = ego.heading + math.radians(yaw)  # positive yaw = to the right, as highway-env turns
        other.position = ego.position + 12.0 * np.array([math.cos(a), math.sin(a)])
        other.heading = a
        diff = np.abs(env.render().astype(int) - empty).sum(axis=2) > 30
        per_view = [int(diff[:, i * w : (i + 1) * w].sum()) for i in range(5)]
        assert int(np.argmax(per_view)) == k, (yaw, per_view)
        assert per_view[k] > 50


def test_driving_settings_are_config_fields_the_environment_only_defaults(tmp_path, monkeypatch) -> None:
    """Backend, horizon and CARLA's server are env fields: those left unset take the environment
    variables when a run resolves its config, which config.json then records, and a resume or a
    sweep that would run another simulator is refused, the field named."""
    from sarl.config import apply_overrides, default_config
    from sarl.rundir import RunDir, resume_conflicts

    plain = DrivingEnvConfig()
    assert plain.resolved({}) == DrivingEnvConfig(action_repeat=4, backend="highway", horizon=1000)
    env = {
        "SARL_DRIVING_BACKEND": "carla",
        "CARLA_HOST": "sim",
        "CARLA_PORT": "3000",
        "SARL_DRIVING_HORIZON": "50",
    }
    g = plain.resolved(env)
    assert (g.backend, g.horizon, g.carla_host, g.carla_port, g.carla_timeout_s) == (
        "carla",
        50,
        "sim",
        3000,
        10.0,
    )
    mine = DrivingEnvConfig(backend="carla", carla_port=4000, horizon=7)
    assert (mine.resolved(env).carla_port, mine.resolved(env).horizon) == (4000, 7)
    with pytest.raises(ValueError, match="SARL_DRIVING_HORIZON='long' is not an integer: it fills"):
        plain.resolved({"SARL_DRIVING_HORIZON": "long"})
    with pytest.raises(ValueError, match="SARL_CARLA_TIMEOUT='soon' is not a number"):
        plain.resolved({"SARL_DRIVING_BACKEND": "carla", "SARL_CARLA_TIMEOUT": "soon"})
    with pytest.raises(ValueError, match="CARLA_PORT='two thousand' is not an integer"):
        plain.resolved({"SARL_DRIVING_BACKEND": "carla", "CARLA_PORT": "two thousand"})
    with pytest.raises(ValueError, match=r"env.carla_port=70000 is out of range.*environment variable"):
        plain.resolved({"SARL_DRIVING_BACKEND": "carla", "CARLA_PORT": "70000"})
    with pytest.raises(ValueError, match=r"env.horizon=0 is out of range.*environment variable"):
        plain.resolved({"SARL_DRIVING_HORIZON": "0"})
    # a run records what it resolved; another simulator later is another experiment
    asked = default_config("driving", "sar")
    RunDir(tmp_path / "run").prepare(asked.resolved(), resume=False)
    stored = RunDir(tmp_path / "run").read_config()
    assert (stored.env.backend, stored.env.horizon) == ("highway", 1000)
    assert resume_conflicts(stored, asked) == []
    monkeypatch.setenv("SARL_DRIVING_BACKEND", "carla")
    assert "env.backend: 'highway' -> 'carla'" in resume_conflicts(stored, asked)
    # each family refuses the other's fields, and a task of the other family
    with pytest.raises(
        ValueError, match="horizon=50 is a driving setting, which the task 'cartpole-swingup'"
    ):
        apply_overrides(default_config("cartpole-swingup"), ["env.horizon=50"])
    with pytest.raises(ValueError, match="compositing='paste' is a DeepMind Control setting, which the task"):
        apply_overrides(asked, ["env.compositing=paste"])
    with pytest.raises(ValueError, match="changes the environment family"):
        apply_overrides(asked, ["env.task=cheetah-run"])
    with pytest.raises(ValueError, match="a CARLA setting, which env.backend='highway'"):
        apply_overrides(asked, ["env.backend=highway", "env.carla_port=2001"])
