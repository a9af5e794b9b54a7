"""The states a policy visits and their views over unseen backgrounds (sarl.analysis.collect),
on the real environment, and the states file that keeps them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sarl.analysis import collect


class ZeroPolicy:
    """A real (constant) policy: enough to walk through an episode."""

    def __init__(self, action_dim: int):
        self.action_dim = action_dim

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return np.zeros(self.action_dim, dtype=np.float32)


@pytest.mark.slow
@pytest.mark.rendering
def test_collect_and_render_on_real_env():
    from sarl.config import DMCEnvConfig
    from sarl.envs import make_env

    env = make_env(DMCEnvConfig(task="cartpole-swingup"), "unseen", seed=0)
    try:
        states = collect.collect_states(
            ZeroPolicy(env.action_dim), env, episodes=1, frame_stack=3, max_states=6
        )
        assert len(states.stacks) == 6 and all(len(s) == 3 for s in states.stacks)
        assert states.true_states.shape[0] == 6 and states.timeline[0] == 0
        # the timeline: the oldest frame's step times the video frames per step (cartpole's 8)
        steps = np.linspace(0, 999 // 8, 6).round().astype(int)  # 125 steps, evenly spaced
        np.testing.assert_array_equal(states.timeline, np.maximum(0, steps - 2) * 8)
        obs, sid, vid = collect.render_views(env, states, [0, 1])
        assert obs.shape == (12, 9, 84, 84) and obs.dtype == np.uint8
        assert sid.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5] and vid.tolist() == [0, 1] * 6
        assert not np.array_equal(obs[0], obs[1])  # same state, other background
        picked = collect.pick_videos(env, 3, seed=0)
        assert picked == sorted(picked) and len(set(picked)) == 3 and picked == collect.pick_videos(env, 3, 0)
        with pytest.raises(ValueError, match="--videos must be >= 2"):
            collect.pick_videos(env, 1, seed=0)
    finally:
        env.close()


def test_videos_are_picked_only_from_an_env_that_counts_them():
    class Counting:
        num_videos, video_names, video_frames_per_step = 4, ["a", "b", "c", "d"], 1

    assert collect.pick_videos(Counting(), 9, seed=1) == [0, 1, 2, 3]  # all, when fewer
    with pytest.raises(ValueError, match="has 0 background video"):
        collect.pick_videos(object(), 3, seed=0)  # not VideoCounting: no videos


def _saved(env: dict) -> collect.SavedStates:
    rng = np.random.default_rng(0)
    states = collect.States(
        stacks=[list(rng.normal(size=(3, 5))) for _ in range(4)],
        timeline=np.arange(4) * 8,
        true_states=rng.normal(size=(4, 5)),
        rewards=rng.random(4),
        episodes=np.array([0, 0, 1, 1]),
    )
    return collect.SavedStates(states, [0, 2], ["v0", "v2"], env, "cartpole-swingup/sar/seed1", 2)


def test_a_states_file_reads_back_what_was_saved_and_is_never_replaced(tmp_path: Path):
    from sarl.config import DMCEnvConfig

    env_cfg = collect.env_as_run(DMCEnvConfig(task="cartpole-swingup", image_size=48))
    path = tmp_path / "s" / "states.npz"
    saved = _saved(env_cfg)
    collect.save_states(path, saved)
    back = collect.load_states(path)
    np.testing.assert_array_equal(np.asarray(back.states.stacks), np.asarray(saved.states.stacks))
    for name in ("timeline", "true_states", "rewards", "episodes"):
        np.testing.assert_array_equal(getattr(back.states, name), getattr(saved.states, name))
    assert (back.videos, back.video_names, back.policy, back.episodes) == (
        [0, 2],
        ["v0", "v2"],
        saved.policy,
        2,
    )
    assert back.env == env_cfg
    with pytest.raises(FileExistsError, match="kept"):
        collect.save_states(path, saved)
    # the runs' env and videos must be the file's
    collect.check_saved_env(path, back, env_cfg, ["v0", "v1", "v2"])
    with pytest.raises(ValueError, match=r"another env config \(in the file -> here: image_size: 48 -> 64\)"):
        collect.check_saved_env(path, back, {**env_cfg, "image_size": 64}, ["v0", "v1", "v2"])
    with pytest.raises(ValueError, match="the background set changed"):
        collect.check_saved_env(path, back, env_cfg, ["v0", "v1", "other"])
    path.write_bytes(b"not a states file")
    with pytest.raises(ValueError, match="is not a sarl tsne states file"):
        collect.load_states(path)


def test_the_committed_states_files_still_load():
    root = Path(__file__).resolve().parents[2] / "results"
    for path in (
        root / "sar_vs_drq" / "cartpole-swingup" / "tsne_states.npz",
        root / "encoder_controls" / "tsne_states.npz",
    ):
        saved = collect.load_states(path)
        assert len(saved.states.stacks) == 300 and len(saved.videos) == 3 and saved.episodes == 10


def test_runs_that_differ_only_in_training_fields_share_the_committed_states():
    """The analysis renders the unseen split alone: ``train_video_choice`` (how training
    episodes pick their video) is left out of what runs and states files are compared by, so the
    100k comparison's runs (random) are measured on the encoder controls' states, made from a
    clean anchor run (alternate); a field that changes the unseen split still counts."""
    import dataclasses

    from sarl.config import apply_overrides
    from sarl.envs import make_env
    from sarl.rundir import RunDir

    root = Path(__file__).resolve().parents[2] / "results"
    path = root / "encoder_controls" / "tsne_states.npz"
    saved = collect.load_states(path)
    run = RunDir(root / "sar_vs_drq_100k" / "cartpole-swingup" / "drq" / "seed1").read_config().resolved()
    env = apply_overrides(run, ["env.backgrounds=builtin"]).env
    assert (
        env.train_video_choice == "random" and saved.env.get("train_video_choice", "alternate") == "alternate"
    )
    names = list(make_env(env, "unseen", seed=0).video_names)
    collect.check_saved_env(path, saved, collect.env_as_run(env), names)
    fewer = dataclasses.replace(env, num_train_videos=3)
    with pytest.raises(ValueError, match="num_train_videos: 2 -> 3"):
        collect.check_saved_env(path, saved, collect.env_as_run(fewer), names)
