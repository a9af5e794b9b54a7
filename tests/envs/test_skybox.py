"""The skybox compositing (the Distracting Control Suite's), measured by rendering, not restated.

Probe videos whose texels encode their own (u, v) in red and green show which part of the
texture each paper task's camera sees, and which way round; uniform black and white frames show
how the floor blends; frames whose value encodes their index show which frame each agent step
renders. Real MuJoCo rendering throughout, at the paper's 84 px.
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from conftest import benchmark_module
from sarl.config import PAPER_TASKS, DMCEnvConfig, EnvConfig, skybox_size_for, train_config_from_dict
from sarl.envs import video as V
from sarl.envs.dmc import DMCEnv
from sarl.envs.skybox import GROUND_MATERIAL
from sarl.envs.video import advance

pytestmark = pytest.mark.rendering

SIZE = 84
FACE = skybox_size_for(SIZE)

#: What each paper task's camera sees of the face, measured on pure-sky pixels (1st-99th
#: percentile of u and v), and the sign of du/dx and dv/dy across the image (x right, y down):
#: -1 on u is mirrored left-right, -1 on v upside down. docs/envs.md has the same table.
SEEN = {
    "cartpole-swingup": ((0.30, 0.70), (0.30, 0.56), (-1, 1)),
    "ball_in_cup-catch": ((0.27, 0.73), (0.54, 1.00), (-1, 1)),
    "cheetah-run": ((0.30, 0.70), (0.30, 0.70), (-1, 1)),
    "reacher-easy": ((0.31, 0.69), (0.31, 0.69), (1, -1)),
    "hopper-stand": ((0.30, 0.70), (0.30, 0.61), (-1, 1)),
}


def _probe(inverse: bool = False) -> np.ndarray:
    """The face with each texel's (u, v) in (red, green), 128 in blue; or 255 minus that."""
    u = np.round((np.arange(FACE) + 0.5) / FACE * 255).astype(np.uint8)
    tex = np.zeros((FACE, FACE, 3), np.uint8)
    tex[..., 0], tex[..., 1], tex[..., 2] = u[None, :], u[:, None], 128
    return 255 - tex if inverse else tex


def _folder(root, videos: dict[str, list[np.ndarray]]) -> str:
    """A ``folder`` background source: one sub-folder of PNG frames per video, sorted by name."""
    for name, frames in videos.items():
        (root / name).mkdir(parents=True)
        for k, f in enumerate(frames):
            Image.fromarray(f).save(root / name / f"{k:03d}.png")
    return str(root)


def _uniform(value: int) -> np.ndarray:
    return np.full((FACE, FACE, 3), value, np.uint8)


@pytest.fixture(scope="module")
def probe_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("probe")
    return _folder(
        root,
        {
            "0_probe": [_probe()] * 2,
            "1_inverse": [_probe(inverse=True)] * 2,
            "2_black": [_uniform(0)] * 2,
            "3_white": [_uniform(255)] * 2,
            "4_unseen": [_uniform(90)] * 2,
        },
    )


def _env(task: str, video_dir: str, **kw) -> DMCEnv:
    cfg = DMCEnvConfig(
        task=task, image_size=SIZE, backgrounds="folder", video_dir=video_dir, num_train_videos=4, **kw
    )
    env = DMCEnv(cfg, "train", seed=0)
    env.reset()
    return env


def _show(env: DMCEnv, video: int) -> np.ndarray:
    """The current state over ``video``'s first frame, ``(S, S, 3)`` int."""
    stack = [env.physics_state()] * env.frame_stack
    return env.render_stack(stack, video, 0)[-3:].transpose(1, 2, 0).astype(int)


def _interior(mask: np.ndarray) -> np.ndarray:
    """``mask`` less its edge: pixels whose 8 neighbours are all in ``mask`` (multisampling
    blends the pixels along an object's edge with what lies behind it)."""
    padded = np.pad(mask, 1)
    h, w = mask.shape
    return np.all(
        [padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0
    )


def _segmentation(env: DMCEnv) -> np.ndarray:
    return env.physics.render(SIZE, SIZE, camera_id=env.camera_id, segmentation=True)


@pytest.mark.parametrize("task", list(SEEN))
def test_camera_sees_the_measured_part_of_the_texture(task, probe_dir):
    env = _env(task, probe_dir)
    try:
        a, b = _show(env, 0), _show(env, 1)
        # Pure sky: the probe and its inverse add up to 255 (no haze, no blending).
        pure = np.all(np.abs(a + b - 255) <= 2, axis=-1)
        assert pure.mean() > 0.5
        ys, xs = np.nonzero(pure)
        u, v = a[..., 0][pure] / 255.0, a[..., 1][pure] / 255.0
        (ulo, uhi), (vlo, vhi), (su, sv) = SEEN[task]
        assert np.percentile(u, [1, 99]) == pytest.approx([ulo, uhi], abs=0.02)
        assert np.percentile(v, [1, 99]) == pytest.approx([vlo, vhi], abs=0.02)
        assert np.sign(np.polyfit(xs, u, 1)[0]) == su
        assert np.sign(np.polyfit(ys, v, 1)[0]) == sv
        # About one texel per pixel across the image at the default face size.
        assert 0.7 <= abs(np.polyfit(xs, u, 1)[0]) * FACE <= 1.1
    finally:
        env.close()


@pytest.mark.parametrize("task", ["cartpole-swingup", "cheetah-run", "reacher-easy"])
def test_a_new_frame_changes_only_background_pixels_and_the_floor_blends_at_alpha(task, probe_dir):
    env = _env(task, probe_dir)
    try:
        model = env.physics.model
        seg = _segmentation(env)
        sky = seg[..., 0] == -1
        geom = np.where(seg[..., 1] == 5, seg[..., 0], -1)
        grid = model.name2id(GROUND_MATERIAL, "material")
        floor = (geom >= 0) & (model.geom_matid[np.maximum(geom, 0)] == grid)
        plane = (geom >= 0) & (model.geom_type[np.maximum(geom, 0)] == 0)
        agent = ~sky & ~plane
        black, white = _show(env, 2), _show(env, 3)
        changed = np.any(black != white, axis=-1)
        # Agent pixels are MuJoCo's alone: the sky reaches only their antialiased edge.
        assert _interior(agent).any() and not changed[_interior(agent)].any()
        assert changed[sky].all()
        # The floor lets (1 - alpha)^2 of the sky through: MuJoCo blends a see-through plane
        # twice (0.49 at the Suite's 0.3). At alpha 0 (reacher) it is not drawn at all, not even
        # in the segmentation, and at alpha 1 (cheetah) it hides the sky.
        if env.ground_alpha == 0.0:
            assert not floor.any()
        else:
            seen = (white - black)[_interior(floor)].mean(axis=-1) / 255.0
            assert np.percentile(seen, [5, 95]) == pytest.approx(
                [(1.0 - env.ground_alpha) ** 2] * 2, abs=0.02
            )
        # Planes of other materials (reacher's four walls) stay opaque.
        walls = plane & ~floor
        if task == "reacher-easy":
            assert walls.any() and not changed[walls].any()
        # The frame shown is the one asked for: the probe's sky decodes to texel coordinates.
        assert not np.array_equal(_show(env, 0), black)
    finally:
        env.close()


def test_frame_shown_at_each_agent_step_and_one_upload_per_change(tmp_path):
    """Frames whose value is 40 + 8k: the sky of every agent step shows the frame the playback
    schedule reaches after ``action_repeat`` physics steps, uploaded once."""
    n = 20
    frames = [_uniform(40 + 8 * k) for k in range(n)]
    root = _folder(tmp_path, {"0_count": frames, "1_other": frames[::-1]})
    cfg = DMCEnvConfig(
        task="cartpole-swingup", image_size=SIZE, backgrounds="folder", video_dir=root, num_train_videos=1
    )
    env = DMCEnv(cfg, "train", seed=5)
    try:
        env.reset()
        info = env.last_info
        frame, direction = info["video_frame"], info["video_direction"]
        sky = _segmentation(env)[..., 0] == -1

        def shown(obs: np.ndarray) -> int:
            value = int(np.median(obs[-3:].transpose(1, 2, 0)[sky]))
            return round((value - 40) / 8)

        uploads0 = env.simulator._skybox.uploads
        changes = 0
        for _ in range(12):
            step = env.step(np.zeros(1, np.float32))
            new = advance(frame, direction, env.action_repeat, n)
            changes += new[0] != frame
            frame, direction = new
            assert step.info["video_frame"] == frame
            assert shown(step.obs) == frame
        assert env.simulator._skybox.uploads - uploads0 == changes
    finally:
        env.close()


def test_resumed_env_shows_the_same_frames_as_one_never_stopped(probe_dir):
    cfg = DMCEnvConfig(task="cartpole-swingup", image_size=SIZE, action_repeat=125, video_dir=None)

    def episode(env) -> list[np.ndarray]:
        obs = [env.reset()]
        while True:
            step = env.step(np.full(1, 0.3, np.float32))
            obs.append(step.obs)
            if step.done:
                return obs

    for split in ("train", "unseen"):
        a = DMCEnv(cfg, split, seed=7)
        episode(a)
        state = a.rng_state()
        expected = episode(a)
        b = DMCEnv(cfg, split, seed=7)
        b.set_rng_state(state)
        got = episode(b)
        assert len(got) == len(expected) == 9
        for x, y in zip(got, expected, strict=True):
            np.testing.assert_array_equal(x, y)
        a.close()
        b.close()


def _videos_chosen(cfg: EnvConfig, seed: int, episodes: int) -> list[str]:
    env = DMCEnv(cfg, "unseen", seed=seed)
    try:
        names = []
        for _ in range(episodes):
            env.reset()
            names.append(env.last_info["background"])
        return names
    finally:
        env.close()


def test_evaluation_videos_drawn_with_replacement_or_in_a_permutation(tmp_path):
    tiny = {f"{k}_v": [np.full((8, 8, 3), 20 * k, np.uint8)] for k in range(7)}
    root = _folder(tmp_path, tiny)
    cfg = DMCEnvConfig(
        task="cartpole-swingup", image_size=16, backgrounds="folder", video_dir=root, num_train_videos=1
    )
    drawn = _videos_chosen(cfg, seed=0, episodes=24)
    assert drawn == _videos_chosen(cfg, seed=0, episodes=24)  # seeded
    assert drawn != _videos_chosen(cfg, seed=1, episodes=24)
    # With replacement: some block of 6 consecutive episodes repeats a video.
    assert any(len(set(drawn[i : i + 6])) < 6 for i in range(0, 24, 6))
    assert len(set(drawn)) == 6
    perm = _videos_chosen(DMCEnvConfig(**{**cfg.__dict__, "eval_video_choice": "permutation"}), 0, 12)
    assert len(set(perm[:6])) == 6 and perm[6:] == perm[:6]


@pytest.mark.parametrize("source", ["builtin", "davis", "folder"])
def test_every_source_and_distraction_shows_in_the_sky(source, tmp_path):
    if source == "davis":
        jpeg = tmp_path / "DAVIS" / "JPEGImages" / "480p"
        from sarl.envs.backgrounds import DAVIS_EVAL_VIDEOS, DAVIS_TRAIN_VIDEOS

        rng = np.random.default_rng(0)
        for name in DAVIS_TRAIN_VIDEOS + DAVIS_EVAL_VIDEOS[:1]:
            (jpeg / name).mkdir(parents=True)
            for k in range(3):
                Image.fromarray(rng.integers(0, 255, (24, 40, 3), dtype=np.uint8)).save(
                    jpeg / name / f"{k:05d}.jpg"
                )
        video_dir = str(tmp_path / "DAVIS")
    elif source == "folder":
        rng = np.random.default_rng(1)
        video_dir = _folder(
            tmp_path / "f", {f"{k}": [rng.integers(0, 255, (30, 50, 3), np.uint8)] * 3 for k in range(3)}
        )
    else:
        video_dir = None
    cfg = DMCEnvConfig(
        task="cartpole-swingup",
        image_size=32,
        backgrounds=source,
        video_dir=video_dir,
        camera_distraction=0.5,
        color_distraction=0.5,
    )
    env = DMCEnv(cfg, "train", seed=2)
    try:
        assert env.simulator._videos[0].frames.shape[1:] == (skybox_size_for(32),) * 2 + (3,)
        first = env.reset()
        stack = [env.physics_state()] * env.frame_stack
        a, b = env.render_stack(stack, 0, 0), env.render_stack(stack, 1, 0)
        assert np.any(a != b)  # two videos, two skies
        second = env.reset()  # a new camera pose and colours
        assert np.any(first != second)
        grid = env.physics.model.name2id(GROUND_MATERIAL, "material")
        assert env.physics.model.mat_rgba[grid, 3] == pytest.approx(0.3)
    finally:
        env.close()


def test_no_video_keeps_the_model_sky_and_floor(probe_dir):
    plain = DMCEnv(DMCEnvConfig(image_size=SIZE, backgrounds="none"), "train", seed=0)
    env = _env("cartpole-swingup", probe_dir)
    try:
        plain.reset()
        grid = plain.physics.model.name2id(GROUND_MATERIAL, "material")
        assert plain.physics.model.mat_rgba[grid, 3] == 1.0
        # render_stack over no video (-1) puts the model's own sky back.
        stack = [env.physics_state()] * env.frame_stack
        own = env.render_stack(stack, -1, 0)
        assert env.simulator._skybox.shown is None
        _show(env, 0)
        np.testing.assert_array_equal(env.render_stack(stack, -1, 0), own)
    finally:
        plain.close()
        env.close()


def test_config_defaults_records_and_refusals():
    cfg = DMCEnvConfig()
    assert (cfg.compositing, cfg.eval_video_choice, cfg.resolved_skybox_size) == ("skybox", "random", 200)
    assert cfg.train_video_choice == "random"
    assert skybox_size_for(64) == 152 and skybox_size_for(400) == 800
    # A config.json written before these fields ran the pasted compositing, the permutation and
    # alternating training videos.
    old = train_config_from_dict({"env": {"task": "cartpole-swingup"}, "method": "drq"})
    assert (old.env.compositing, old.env.eval_video_choice) == ("paste", "permutation")
    assert old.env.train_video_choice == "alternate"
    new = train_config_from_dict({"method": "drq"})
    assert (new.env.compositing, new.env.train_video_choice) == ("skybox", "random")
    with pytest.raises(ValueError, match="train_video_choice"):
        DMCEnvConfig(train_video_choice="permutation")
    with pytest.raises(ValueError, match="skybox_size=100 is used only by env.compositing='skybox'"):
        train_config_from_dict({"env": {"compositing": "paste", "skybox_size": 100}, "method": "drq"})
    with pytest.raises(ValueError, match="skybox_size"):
        train_config_from_dict({"env": {"compositing": "skybox", "skybox_size": 900}, "method": "drq"})


def test_video_cache_is_bounded(monkeypatch):
    V.clear_cache()
    monkeypatch.setattr(V, "CACHE_MAX_BYTES", 250)
    for k in range(4):
        V.cache_put(("t", k), np.zeros(100, np.uint8))
    assert V.cache_bytes() == 200 and V.cache_get(("t", 0)) is None and V.cache_get(("t", 3)) is not None
    V.cache_get(("t", 2))  # most recent now: ("t", 3) goes next
    V.cache_put(("t", 4), np.zeros(100, np.uint8))
    assert V.cache_get(("t", 3)) is None and V.cache_get(("t", 2)) is not None
    V.cache_put(("big",), np.zeros(1000, np.uint8))  # larger than the bound: kept alone
    assert V.cache_bytes() == 1000
    V.clear_cache()


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_suites_800_texel_face_rendered_bit_for_bit(task, tmp_path):
    """At ``skybox_size=800`` each 84-px render equals the Suite's own bit for bit (its
    background code ported in benchmarks/suite_fidelity.py: floor, texture, resize, upload,
    render), on a real photograph stretched from 854x480 as DAVIS frames are, in two states of an
    episode."""
    fidelity = benchmark_module("suite_fidelity")
    files = fidelity.photo_folder(tmp_path)
    cfg = DMCEnvConfig(
        task=task,
        image_size=SIZE,
        backgrounds="folder",
        video_dir=str(tmp_path),
        num_train_videos=1,
        skybox_size=800,
    )
    env = DMCEnv(cfg, "train", seed=0)
    suite = fidelity.SuiteBackground(task, env.simulator.physics_seed, SIZE)
    try:
        env.reset()
        for state in fidelity.episode_states(env, 2):
            ours = env.render_stack([state] * env.frame_stack, 0, 0)[-3:].transpose(1, 2, 0).astype(int)
            np.testing.assert_array_equal(ours, suite.render(files[0], state))
    finally:
        env.close()
        suite.close()


def test_default_face_renders_what_the_suites_800_texel_face_renders(tmp_path):
    """The 200-texel face (84 px) against the Suite's 800: the same 480p frames, the same state;
    per pixel at most 1.5/255 apart on average and 12/255 at the 99th percentile
    (docs/envs.md has the measured figures)."""
    from sarl.envs import builtin_videos as builtin

    frames = builtin.generate_builtin(builtin.BUILTIN_EVAL[3], 480, 2)  # 480 x 853, like DAVIS
    root = _folder(tmp_path, {"0_a": list(frames), "1_b": list(frames[::-1])})
    for task in SEEN:
        renders = []
        for size in (None, 800):
            cfg = DMCEnvConfig(
                task=task,
                image_size=SIZE,
                backgrounds="folder",
                video_dir=root,
                num_train_videos=1,
                skybox_size=size,
            )
            env = DMCEnv(cfg, "train", seed=0)
            env.reset()
            renders.append(_show(env, 0))
            env.close()
        diff = np.abs(renders[0] - renders[1])
        assert diff.mean() <= 1.5 and np.percentile(diff, 99) <= 12, (
            task,
            diff.mean(),
            np.percentile(diff, 99),
        )


def test_records_made_before_the_skybox_read_as_pasted_everywhere():
    """The committed 50k records and their states file predate env.compositing: both read as
    paste and permutation, so `sarl tsne --states-file` still accepts them together."""
    import json
    from pathlib import Path

    from sarl.analysis import collect
    from sarl.rundir import config_diff

    root = Path(__file__).resolve().parents[2] / "results" / "sar_vs_drq" / "cartpole-swingup"
    cfg = train_config_from_dict(json.loads((root / "sar" / "seed1" / "config.json").read_text()))
    assert (cfg.env.compositing, cfg.env.eval_video_choice) == ("paste", "permutation")
    assert cfg.env.train_video_choice == "alternate"
    saved = collect.load_states(root / "tsne_states.npz")
    assert saved.env["compositing"] == "paste"
    # (as `sarl tsne` compares them: fields added since, and the action repeat, filled in)
    assert config_diff(collect.env_as_run(DMCEnvConfig(**saved.env)), collect.env_as_run(cfg.env)) == []
