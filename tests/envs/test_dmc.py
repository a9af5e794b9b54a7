"""Distracted DMC environments: compositing, stacking, action repeat, seeding, hooks, gym adapter.

Real MuJoCo rendering throughout (EGL/OSMesa chosen by sarl.envs.rendering; conftest.py sets the
MUJOCO_GL default); small images and few steps keep this fast on a 2-core machine. The wrappers
themselves are tested without rendering in tests/envs/test_wrappers.py.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from conftest import rollout
from sarl.config import DMCEnvConfig, EnvConfig
from sarl.envs import make_env, rendering
from sarl.envs.base import PixelEnv
from sarl.envs.dmc import DMCEnv, DMCSimulator
from sarl.envs.wrappers import ActionRepeat, FrameStack

# Every test here builds a MuJoCo rendering context (even the task-name check probes the backend).
pytestmark = pytest.mark.rendering

SIZE = 64


def _cfg(task: str = "cartpole-swingup", **kw) -> EnvConfig:
    kw.setdefault("image_size", SIZE)
    return DMCEnvConfig(task=task, **kw)


def _actions(env, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, env.action_dim).astype(np.float32) for _ in range(n)]


def _frame_after(frame: int, direction: int, steps: int, env: DMCEnv, video: int) -> int:
    """The video frame ``steps`` agent steps after ``frame`` (playing in ``direction``)."""
    from sarl.envs.video import advance

    n = env._videos[video].num_frames
    return advance(frame, direction, steps * env.video_frames_per_step, n)[0]


def _segmentation(env: DMCEnv, state: np.ndarray) -> np.ndarray:
    """Segmentation of ``state`` straight from dm_control (independent of the env's compositor)."""
    saved = env.physics_state()
    env.physics.set_state(state)
    env.physics.forward()
    seg = env.physics.render(SIZE, SIZE, camera_id=env.camera_id, segmentation=True)
    plain = env.physics.render(SIZE, SIZE, camera_id=env.camera_id)
    env.physics.set_state(saved)
    env.physics.forward()
    return seg, plain


# --------------------------------------------------------------------------------------------
# pasted compositing: the agent's pixels never change (the skybox: tests/envs/test_skybox.py)
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["cartpole-swingup", "cheetah-run", "reacher-easy"])
def test_paste_changes_only_background_pixels(task):
    env = make_env(_cfg(task, compositing="paste"), "train", seed=3)
    try:
        env.reset()
        for a in _actions(env, 3):
            env.step(a)
        state = env.physics_state()
        stack = [state] * env.frame_stack
        a = env.render_stack(stack, video=0, start_frame=5)[-3:].transpose(1, 2, 0)
        b = env.render_stack(stack, video=1, start_frame=5)[-3:].transpose(1, 2, 0)
        seg, plain = _segmentation(env, state)
        sky = seg[..., 0] == -1
        plane = (seg[..., 1] == 5) & np.isin(seg[..., 0], np.flatnonzero(env.physics.model.geom_type == 0))
        alpha = env.ground_alpha
        background = sky | (plane if alpha < 1.0 else np.zeros_like(plane))
        agent = ~(sky | plane)
        assert agent.any() and background.any()
        differs = np.any(a != b, axis=-1)
        # Different backgrounds: pixels differ only where the background shows...
        assert not differs[~background].any()
        # ...and do differ there (two unrelated videos disagree almost everywhere).
        assert differs[background].mean() > 0.8
        # The agent's pixels are exactly dm_control's own rendering.
        np.testing.assert_array_equal(a[agent], plain[agent])
        np.testing.assert_array_equal(b[agent], plain[agent])
        if alpha == 1.0:  # opaque floor (cheetah): floor pixels untouched as well
            np.testing.assert_array_equal(a[plane], plain[plane])
        # Sky pixels are the video frame itself.
        video = env._videos[0].frames[_frame_after(5, 1, env.frame_stack - 1, env, 0)]
        np.testing.assert_array_equal(a[sky], video[sky])
    finally:
        env.close()


def test_ground_alpha_presets_and_override():
    assert DMCEnv(_cfg("cheetah-run", backgrounds="none"), "train", 0).ground_alpha == 1.0
    assert DMCEnv(_cfg("reacher-easy", backgrounds="none"), "train", 0).ground_alpha == 0.0
    env = DMCEnv(_cfg("hopper-stand", backgrounds="none"), "train", 0)
    assert env.ground_alpha == 0.3 and env.action_repeat == 4
    assert DMCEnv(_cfg(ground_alpha=0.7, backgrounds="none"), "train", 0).ground_alpha == 0.7


# --------------------------------------------------------------------------------------------
# frame stack, action repeat, render count
# --------------------------------------------------------------------------------------------


def test_frame_stack_shifts_one_frame_per_step():
    env = make_env(_cfg(frame_stack=3), "train", seed=0)
    # The shared wrappers around the task: FrameStack(ActionRepeat(DMCSimulator)), hooks read through.
    assert isinstance(env, DMCEnv) and isinstance(env, FrameStack) and isinstance(env, PixelEnv)
    assert isinstance(env.env, ActionRepeat) and env.env.env is env.simulator
    assert isinstance(env.simulator, DMCSimulator) and env.simulator.frame_shape == (SIZE, SIZE, 3)
    assert env.physics is env.simulator.physics and env.action_dim == env.simulator.action_dim == 1
    obs = env.reset()
    assert obs.shape == env.obs_shape == (9, SIZE, SIZE) and obs.dtype == np.uint8
    np.testing.assert_array_equal(obs[0:3], obs[3:6])
    np.testing.assert_array_equal(obs[3:6], obs[6:9])
    history = [obs[6:9]]
    for a in _actions(env, 4):
        new = env.step(a).obs
        np.testing.assert_array_equal(new[0:6], obs[3:9])  # older frames shift down by one
        assert np.any(new[6:9] != obs[6:9])  # and a fresh frame enters
        history.append(new[6:9])
        obs = new
    np.testing.assert_array_equal(obs, np.concatenate(history[-3:]))


def test_action_repeat_matches_plain_dm_control_and_renders_once(monkeypatch):
    import mujoco
    from dm_control import suite

    cfg = _cfg("cartpole-swingup")
    env = DMCEnv(cfg, "train", seed=11)
    assert env.action_repeat == 8  # the paper's preset for cartpole-swingup
    ref = suite.load("cartpole", "swingup", task_kwargs={"random": env.physics_seed})
    env.reset()
    ref.reset()
    np.testing.assert_array_equal(env.physics_state(), ref.physics.get_state())
    calls = {"n": 0}
    real = mujoco.mjr_render

    def counting(*args):
        calls["n"] += 1
        return real(*args)

    uploads = {"n": 0}
    real_upload = mujoco.mjr_uploadTexture

    def counting_upload(*args):
        uploads["n"] += 1
        return real_upload(*args)

    monkeypatch.setattr(mujoco, "mjr_render", counting)
    monkeypatch.setattr(mujoco, "mjr_uploadTexture", counting_upload)
    renders0 = env.render_count
    dt = ref.control_timestep()
    for k, a in enumerate(_actions(env, 4), start=1):
        r = env.step(a)
        expected = sum(float(ref.step(a).reward) for _ in range(8))
        assert r.reward == pytest.approx(expected, rel=0, abs=1e-12)
        assert env.physics.data.time == pytest.approx(ref.physics.data.time)
        assert env.physics.data.time == pytest.approx(k * 8 * dt)
        np.testing.assert_array_equal(env.physics_state(), ref.physics.get_state())
    # One colour render per agent step, and one upload of the skybox frame before it (the video
    # moves 8 frames inside the repeat; only the rendered one is uploaded).
    assert env.render_count - renders0 == 4
    assert calls["n"] == 4 and uploads["n"] == 4
    # Pasting renders a segmentation pass besides, and uploads nothing.
    paste = DMCEnv(dataclasses.replace(cfg, compositing="paste"), "train", seed=11)
    paste.reset()
    calls["n"] = uploads["n"] = 0
    for a in _actions(paste, 3):
        paste.step(a)
    assert calls["n"] == 3 * 2 and uploads["n"] == 0
    plain = DMCEnv(dataclasses.replace(cfg, backgrounds="none"), "train", seed=11)
    plain.reset()
    calls["n"] = 0
    for a in _actions(plain, 3):
        plain.step(a)
    assert calls["n"] == 3 and uploads["n"] == 0


def test_episode_truncates_after_1000_physics_steps():
    env = make_env(_cfg("cartpole-swingup", action_repeat=125, backgrounds="none"), "train", seed=0)
    env.reset()
    results = [env.step(np.zeros(env.action_dim, np.float32)) for _ in range(8)]
    assert [r.truncated for r in results] == [False] * 7 + [True]
    assert not any(r.terminated for r in results)
    assert env.physics.data.time == pytest.approx(1000 * 0.01)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(env.action_dim, np.float32))
    env.reset()
    assert env.step(np.zeros(env.action_dim, np.float32)).truncated is False


def test_action_validation():
    env = make_env(_cfg(backgrounds="none"), "train", seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], np.float32))


# --------------------------------------------------------------------------------------------
# seeding and background schedule
# --------------------------------------------------------------------------------------------


def _rollout(env, n: int = 4):
    obs, _, infos = rollout(env, _actions(env, n))
    return np.stack(obs), infos


def test_seeding_is_reproducible():
    cfg = _cfg("walker-walk")
    a_obs, a_info = _rollout(make_env(cfg, "train", seed=5))
    b_obs, b_info = _rollout(make_env(cfg, "train", seed=5))
    c_obs, c_info = _rollout(make_env(cfg, "train", seed=6))
    np.testing.assert_array_equal(a_obs, b_obs)
    assert a_info == b_info
    assert np.any(a_obs != c_obs)
    env = make_env(cfg, "train", seed=6)
    env.reseed(5)  # the gym adapter's reset(seed=...)
    r_obs, _ = _rollout(env)
    np.testing.assert_array_equal(a_obs, r_obs)


def test_background_schedule_and_info():
    env = make_env(_cfg(backgrounds="builtin", train_video_choice="alternate"), "train", seed=2)
    names = []
    for _ in range(4):
        env.reset()
        info0 = env.last_info
        r = env.step(np.zeros(env.action_dim, np.float32))
        names.append(r.info["background"])
        assert r.info["background"] == info0["background"]
        # The video plays on action_repeat frames per agent step (bouncing at the ends).
        assert r.info["video_frame"] == _frame_after(
            info0["video_frame"], info0["video_direction"], 1, env, env._video_index
        )
        assert r.info["video_frame"] != info0["video_frame"]
    assert names == [env.video_names[i % 2] for i in range(4)]  # alternate episode by episode
    unseen = make_env(_cfg(), "unseen", seed=2)
    assert unseen.num_videos == 30
    shown = set()
    for _ in range(5):
        unseen.reset()
        shown.add(unseen.last_info["background"])
    assert len(shown) == 5 and not shown & set(env.video_names)  # rotation over unseen videos


@pytest.fixture(scope="module")
def four_videos(tmp_path_factory) -> str:
    """A ``folder`` source of four one-frame videos (16x16 PNGs): three train, one evaluates."""
    from PIL import Image

    root = tmp_path_factory.mktemp("four")
    for k in range(4):
        (root / f"v{k}").mkdir()
        Image.fromarray(np.full((16, 16, 3), 40 * k, np.uint8)).save(root / f"v{k}" / "0.png")
    return str(root)


def _training_videos(env: DMCEnv, episodes: int) -> list[int]:
    """The training video of each of the next ``episodes`` episodes, by index."""
    out = []
    for _ in range(episodes):
        env.reset()
        out.append(env.video_names.index(env.last_info["background"]))
    return out


def test_training_videos_drawn_at_random_by_default_or_alternated(four_videos):
    """By default each training episode draws its video uniformly with replacement from the
    seeded background stream (the Suite's ``random_state.choice``); ``alternate`` takes them in
    turn; a checkpointed stream replays the draws exactly."""
    assert DMCEnvConfig().train_video_choice == "random"
    kw = dict(image_size=16, backgrounds="folder", video_dir=four_videos, num_train_videos=3)
    kw["render_quality"] = "draft"
    env = make_env(_cfg(**kw), "train", seed=4)
    alternating = make_env(_cfg(train_video_choice="alternate", **kw), "train", seed=4)
    other = make_env(_cfg(**kw), "train", seed=99)
    try:
        drawn = _training_videos(env, 12)
        env.reseed(4)
        assert _training_videos(env, 12) == drawn  # seeded
        env.reseed(5)
        assert _training_videos(env, 12) != drawn
        assert set(drawn) == {0, 1, 2}
        assert any(a == b for a, b in zip(drawn, drawn[1:], strict=False))  # with replacement
        assert drawn != [i % 3 for i in range(12)]
        assert _training_videos(alternating, 7) == [0, 1, 2, 0, 1, 2, 0]
        # Resumed from the state after 5 episodes, the next ones draw what the original drew.
        env.reseed(4)
        _training_videos(env, 5)
        other.set_rng_state(env.rng_state())
        assert _training_videos(other, 7) == drawn[5:]
    finally:
        for e in (env, alternating, other):
            e.close()


def test_static_background_keeps_its_frame():
    env = make_env(_cfg(dynamic=False), "train", seed=0)
    env.reset()
    f0 = env.last_info["video_frame"]
    frames = {env.step(a).info["video_frame"] for a in _actions(env, 3)}
    assert frames == {f0}


# --------------------------------------------------------------------------------------------
# analysis hooks
# --------------------------------------------------------------------------------------------


def test_true_state_gives_angles_as_cos_and_sin():
    """cartpole's true state is the task's observation: cart position, cos and sin of the pole
    angle, both velocities. A pole spun round reads the same as before (its qpos angle does not)."""
    env = make_env(_cfg(), "train", seed=0)
    env.reset()
    q, v = env.physics.data.qpos, env.physics.data.qvel
    want = [q[0], np.cos(q[1]), np.sin(q[1]), v[0], v[1]]
    np.testing.assert_allclose(env.true_state(), want, rtol=1e-12, atol=1e-12)
    before = env.true_state()
    env.physics.data.qpos[1] += 4 * np.pi  # two turns
    env.physics.forward()
    np.testing.assert_allclose(env.true_state(), before, atol=1e-12)
    env.close()


def test_render_stack_does_not_disturb_episode_and_matches_rollout():
    cfg = _cfg("cheetah-run")
    a, b = make_env(cfg, "train", seed=4), make_env(cfg, "train", seed=4)
    a.reset(), b.reset()
    acts = _actions(a, 6)
    states, obs, infos = [], [], []
    for act in acts[:3]:
        ra, rb = a.step(act), b.step(act)
        states.append(a.physics_state())
        obs.append(ra.obs)
        infos.append(ra.info)
        np.testing.assert_array_equal(ra.obs, rb.obs)
    oldest = infos[0]  # the video frame and direction of the oldest frame in the current stack
    again = a.render_stack(
        states, video=a._video_index, start_frame=oldest["video_frame"], direction=oldest["video_direction"]
    )
    np.testing.assert_array_equal(again, obs[-1])  # re-rendering reproduces the observation
    other = a.render_stack(states, video=1 - a._video_index, start_frame=0)
    assert other.shape == a.obs_shape and np.any(other != again)
    for act in acts[3:]:  # both envs continue bit-identically
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra.obs, rb.obs)
        assert ra.reward == rb.reward
        np.testing.assert_array_equal(a.physics_state(), b.physics_state())
    # the task's state observation: cheetah's qpos without the root's x position, then qvel
    np.testing.assert_array_equal(
        a.true_state(), np.concatenate([a.physics.data.qpos[1:], a.physics.data.qvel])
    )
    assert a.num_videos == 2 and len(a.video_names) == 2
    with pytest.raises(ValueError, match="3 states"):
        a.render_stack(states[:2], video=0, start_frame=0)
    with pytest.raises(ValueError, match="out of range"):
        a.render_stack(states, video=2, start_frame=0)


# --------------------------------------------------------------------------------------------
# colour and camera distractions
# --------------------------------------------------------------------------------------------


def test_color_and_camera_distractions_change_pixels_not_physics():
    base_cfg = _cfg("walker-walk", backgrounds="none")
    plain = make_env(base_cfg, "train", seed=1)
    color = make_env(dataclasses.replace(base_cfg, color_distraction=0.5), "train", seed=1)
    camera = make_env(dataclasses.replace(base_cfg, camera_distraction=1.0), "train", seed=1)
    mat0 = plain.physics.model.mat_rgba.copy()
    o_plain, o_color, o_cam = plain.reset(), color.reset(), camera.reset()
    np.testing.assert_array_equal(plain.physics_state(), color.physics_state())
    np.testing.assert_array_equal(plain.physics_state(), camera.physics_state())
    assert np.any(o_plain != o_color) and np.any(o_plain != o_cam)
    delta = np.abs(color.physics.model.mat_rgba[:, :3] - mat0[:, :3])
    assert delta.max() > 0.05 and delta.max() <= 0.5 + 1e-6
    cam = camera.camera_id  # the pose rendered: where MuJoCo placed the camera
    moved = np.linalg.norm(camera.physics.data.cam_xpos[cam] - plain.physics.data.cam_xpos[cam])
    assert moved > 1e-3
    first = color.physics.model.mat_rgba.copy()
    color.reset()  # a new episode draws new colours from the originals (no drift)
    assert np.any(color.physics.model.mat_rgba != first)
    assert np.abs(color.physics.model.mat_rgba[:, :3] - mat0[:, :3]).max() <= 0.5 + 1e-6
    model = color.physics.model
    color.close()
    np.testing.assert_array_equal(model.mat_rgba, mat0)  # original colours restored


def test_shadow_map_is_dm_controls_2048_and_a_smaller_one_changes_pixels(monkeypatch):
    """The renders use dm_control's 2048x2048 shadow map (its models' ``<quality shadowsize>``):
    a 1024 map, 15-45% less CPU per render on llvmpipe, already moves shadow edges at 84 px
    (here on cartpole, within the first states of an episode; docs/performance.md has every
    paper task), so the smaller map is not taken."""
    from dm_control import suite

    env = make_env(_cfg(image_size=84, backgrounds="none"), "train", seed=0)
    load = suite.load

    def load_1024(*args, **kwargs):
        task = load(*args, **kwargs)
        task.physics.model.vis.quality.shadowsize = 1024  # before the camera makes the context
        return task

    monkeypatch.setattr(suite, "load", load_1024)
    small = make_env(_cfg(image_size=84, backgrounds="none"), "train", seed=0)
    try:
        assert env.physics.model.vis.quality.shadowsize == 2048
        assert small.physics.model.vis.quality.shadowsize == 1024
        env.reset()
        rng = np.random.default_rng(3)
        differ = []
        for _ in range(3):
            for _ in range(5):
                env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
            state = [env.physics_state()] * env.frame_stack
            differ.append(bool(np.any(env.render_stack(state, -1, 0) != small.render_stack(state, -1, 0))))
        assert any(differ), differ
    finally:
        env.close()
        small.close()


def test_draft_rendering_switches_off_shadows_and_reflections_only():
    """``render_quality="draft"``: the same physics, rewards and backgrounds; each image is what
    the full renderer draws with MuJoCo's shadow and reflection passes switched off, and differs
    from the full image."""
    import mujoco

    full = make_env(_cfg(), "train", seed=2)
    draft = make_env(_cfg(render_quality="draft"), "train", seed=2)
    acts = _actions(full, 4)
    o_full, r_full, i_full = rollout(full, acts)
    o_draft, r_draft, i_draft = rollout(draft, acts)
    assert r_full == r_draft and i_full == i_draft  # rewards, background video and frame
    np.testing.assert_array_equal(full.physics_state(), draft.physics_state())
    assert all(np.any(a != b) for a, b in zip(o_full, o_draft, strict=True))
    flags = full.simulator._camera.scene.flags
    assert flags[mujoco.mjtRndFlag.mjRND_SHADOW] and flags[mujoco.mjtRndFlag.mjRND_REFLECTION]
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    np.testing.assert_array_equal(full.render(), draft.render())


# --------------------------------------------------------------------------------------------
# task names, rendering backend, gym adapter
# --------------------------------------------------------------------------------------------


def test_unknown_task_lists_valid_tasks():
    with pytest.raises(ValueError) as err:
        make_env(_cfg("cartpole-flip"), "train", seed=0)
    msg = str(err.value)
    assert "cartpole-flip" in msg
    for name in (
        "cartpole-swingup",
        "finger-spin",
        "walker-walk",
        "humanoid-run",
        "quadruped-walk",
        "driving",
    ):
        assert name in msg
    with pytest.raises(ValueError, match="split"):
        make_env(_cfg(), "test", seed=0)  # type: ignore[arg-type]


def test_any_suite_task_loads_with_default_repeat():
    env = make_env(_cfg("pendulum-swingup", backgrounds="none"), "train", seed=0)
    assert env.action_repeat == 4 and env.camera_id == 0
    assert env.reset().shape == (9, SIZE, SIZE)
    quad = DMCEnv(_cfg("quadruped-walk", backgrounds="none"), "train", seed=0)
    assert quad.camera_id == 2


def test_rendering_backend_selection(monkeypatch):
    assert rendering.ensure_gl_backend() in ("egl", "osmesa")
    ok, detail = rendering.probe_backend(os.environ["MUJOCO_GL"])
    assert ok, detail
    monkeypatch.setattr(rendering, "_selected", None)
    monkeypatch.setenv("MUJOCO_GL", "directx")
    with pytest.raises(ValueError, match="directx"):
        rendering.ensure_gl_backend()
    # No working backend at all: one error naming the Debian packages.
    monkeypatch.setattr(rendering, "_selected", None)
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.delitem(__import__("sys").modules, "dm_control._render", raising=False)
    monkeypatch.setattr(rendering, "probe_backend", lambda backend: (False, f"{backend} missing"))
    with pytest.raises(RuntimeError) as err:
        rendering.ensure_gl_backend()
    for pkg in ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0", "libosmesa6"):
        assert pkg in str(err.value)


def test_gym_adapter_passes_env_checker():
    from gymnasium.utils.env_checker import check_env

    from sarl.envs.gym import make_gym_env

    env = make_gym_env(_cfg("cartpole-swingup", image_size=32, backgrounds="builtin"), "train", seed=0)
    check_env(env, skip_render_check=False)
    obs, info = env.reset(seed=3)
    assert obs.shape == (9, 32, 32) and obs.dtype == np.uint8 and "background" in info
    obs2, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs2) and isinstance(reward, float)
    assert terminated is False and truncated is False
    assert env.render().shape == (32, 32, 3)
    np.testing.assert_array_equal(env.render(), obs2[-3:].transpose(1, 2, 0))
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(again, obs)
    env.close()
