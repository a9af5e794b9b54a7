"""Invariance score, linear probe and t-SNE helpers on hand-made encoders and hand-computed values.

Synthetic observations: a white 4x4 square at the state's position drawn over one of several
noise backgrounds (values <= 200, so never white, and never in the top-left corner). Two
hand-made encoders: one reads only the square (ignores the background), one reads only the
corner (only the background). The ``slow`` tests at the end run the real env and ``sarl tsne``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from sarl.commands import tsne as tsne_cmd
from sarl.report import invariance, tsne

SIZE = 32


class SquareEncoder(nn.Module):
    """Centroid of the white pixels: ignores the background by construction."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        white = (obs == 255).all(dim=1).float()  # (N, H, W)
        ys, xs = torch.meshgrid(
            torch.arange(SIZE, dtype=torch.float32), torch.arange(SIZE, dtype=torch.float32), indexing="ij"
        )
        n = white.sum(dim=(1, 2))
        return torch.stack([(white * xs).sum(dim=(1, 2)) / n, (white * ys).sum(dim=(1, 2)) / n], dim=1) / SIZE


class CornerEncoder(nn.Module):
    """Mean colour of the top-left 6x6 corner, where the square never is: reads only the background."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, :, :6, :6].float().mean(dim=(2, 3)) / 255.0


def synthetic(num_states: int = 40, num_backgrounds: int = 3, seed: int = 0):
    """``(obs (N, 3, S, S) uint8, state_ids, bg_ids, positions (num_states, 2))``, state-major rows."""
    rng = np.random.default_rng(seed)
    backgrounds = rng.integers(0, 201, size=(num_backgrounds, 3, SIZE, SIZE), dtype=np.uint8)
    positions = rng.integers(8, SIZE - 4, size=(num_states, 2))
    obs, sid, bid = [], [], []
    for i, (x, y) in enumerate(positions):
        for b in range(num_backgrounds):
            img = backgrounds[b].copy()
            img[:, y : y + 4, x : x + 4] = 255
            obs.append(img)
            sid.append(i)
            bid.append(b)
    return np.stack(obs), np.array(sid), np.array(bid), positions.astype(np.float64)


def test_invariance_score_hand_computed():
    # state 0 at (0,0) and (1,0); state 1 at (0,3) and (1,3)
    lat = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0], [1.0, 3.0]])
    r = invariance.invariance_score(lat, np.array([0, 0, 1, 1]))
    assert r["same_state_distance"] == pytest.approx(1.0) and r["same_pairs"] == 2
    diff = (3 + math.sqrt(10) + math.sqrt(10) + 3) / 4
    assert r["different_state_distance"] == pytest.approx(diff) and r["different_pairs"] == 4
    assert r["score"] == pytest.approx(1.0 / diff)
    # chunked pair sums give the same numbers
    same, d, _, _ = invariance._pair_means(lat, np.array([0, 0, 1, 1]), chunk=1)
    assert (same, d) == pytest.approx((1.0, diff))
    with pytest.raises(ValueError, match="state_ids"):
        invariance.invariance_score(lat, np.array([0, 1]))


def test_background_blind_encoder_scores_zero_and_probes_well():
    obs, sid, _, pos = synthetic()
    lat = invariance.encode_observations(SquareEncoder(), obs, batch_size=16)
    assert lat.shape == (len(obs), 2)
    r = invariance.invariance_score(lat, sid)
    assert r["score"] == 0.0  # every rendering of a state has exactly the same latent
    probe = invariance.linear_probe_r2(lat, pos[sid], sid, alpha=1e-6)
    assert probe["r2"] == pytest.approx(1.0, abs=1e-6) and probe["split"] == "state"
    assert (probe["folds"], probe["rows"]) == (5, len(obs))  # 40 states in 5 folds, every row predicted


def test_encode_observations_through_the_agents_encode_is_what_the_agent_computes():
    """With an agent's ``encode`` the latents are the agent's own features, in its precision and
    layout (bf16 autocast, channels_last), batch by batch; the bare encoder module gives the fp32
    features instead."""
    from sarl.agent import SACAgent
    from sarl.config import AgentConfig

    torch.manual_seed(0)
    cfg = AgentConfig(hidden_dim=16, num_filters=4, feature_dim=8, precision="bf16", channels_last=True)
    agent = SACAgent((9, 16, 16), 1, cfg)
    obs = np.random.default_rng(0).integers(0, 256, (5, 9, 16, 16), dtype=np.uint8)
    lat = invariance.encode_observations(agent.encode, obs)
    assert lat.dtype == np.float32 and lat.shape == (5, 8)
    np.testing.assert_array_equal(lat, agent.encode(torch.as_tensor(obs)).numpy())
    fp32 = invariance.encode_observations(agent.encoder, obs)
    assert np.abs(lat - fp32).max() > 1e-3  # the bf16 pass, not the module's fp32 one
    rows = [agent.encode(torch.as_tensor(obs[a : a + 2])).numpy() for a in (0, 2, 4)]
    np.testing.assert_array_equal(
        invariance.encode_observations(agent.encode, obs, batch_size=2), np.concatenate(rows)
    )


def test_background_reading_encoder_scores_badly_and_probes_badly():
    obs, sid, _, pos = synthetic()
    lat = invariance.encode_observations(CornerEncoder(), obs)
    r = invariance.invariance_score(lat, sid)
    # same-state pairs always differ in background; a third of the different-state pairs share it
    # (distance 0), so the score is about 1 / (2/3) = 1.5
    assert r["score"] >= 1.0
    assert r["score"] == pytest.approx(1.5, rel=0.1)
    assert invariance.linear_probe_r2(lat, pos[sid], sid)["r2"] < 0.2


def test_linear_probe_holds_out_whole_groups():
    rng = np.random.default_rng(1)
    lat = rng.normal(size=(60, 5))
    w = rng.normal(size=(5, 3))
    targets = lat @ w
    targets[:, 2] = 7.0  # a constant dimension is dropped
    groups = np.repeat(np.arange(4), 15)
    r = invariance.linear_probe_r2(lat, targets, np.arange(60), groups=groups, alpha=1e-8)
    assert (r["split"], r["dims"], r["folds"], r["rows"]) == ("episode", 2, 4, 60)  # one episode a fold
    assert r["r2"] == pytest.approx(1.0, abs=1e-9)
    with pytest.raises(ValueError, match="at least 2 distinct"):
        invariance.linear_probe_r2(lat[:3], targets[:3], np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="at least 2 folds, got folds=1"):
        invariance.linear_probe_r2(lat, targets, np.arange(60), folds=1)


def test_linear_probe_r2_by_hand():
    """Two episodes, one latent and one target dimension, a vanishing penalty (ordinary least
    squares; standardising does not change its predictions). Episode A: x = 0, 1 and y = 0, 1;
    episode B: x = 2, 3 and y = 4, 6. Fitted on B (y = 2x), A is predicted 0, 2; fitted on A
    (y = x), B is predicted 2, 3. Over all four rows: SSE = 0 + 1 + 4 + 9 = 14 and, about the
    mean 2.75, SST = 22.75, so R^2 = 1 - 14 / 22.75 = 5/13. (On B's rows alone, as a single
    held-out episode, it would be 1 - 13 / 2 = -5.5.)"""
    x = np.array([[0.0], [1.0], [2.0], [3.0]])
    y = np.array([0.0, 1.0, 4.0, 6.0])
    r = invariance.linear_probe_r2(x, y, np.arange(4), groups=np.array([0, 0, 1, 1]), alpha=1e-10)
    assert r["r2"] == pytest.approx(5 / 13, abs=1e-8) and (r["folds"], r["dims"]) == (2, 1)


def test_linear_probe_never_sees_a_held_out_state_or_episode():
    """Each state's latent is a random 100-d vector (the same under its 3 backgrounds) and its
    target a random number: nothing to learn across states. Were a state's renderings split
    between training and test rows, a ridge with more dimensions than states would look them
    up (R^2 near 1); held out whole, R^2 is at most about 0. Likewise for episodes: states of
    one episode share its latent offset and its target, so a split by states leaks, one by
    episodes does not."""
    rng = np.random.default_rng(0)
    sid = np.repeat(np.arange(40), 3)
    lat = rng.normal(size=(40, 100))[sid]
    y = rng.normal(size=40)[sid]
    assert invariance.linear_probe_r2(lat, y, sid, alpha=1e-3)["r2"] < 0.1
    rows = np.arange(120)  # every rendering its own "state": the renderings of a state leak
    assert invariance.linear_probe_r2(lat, y, rows, alpha=1e-3)["r2"] > 0.9
    episodes = np.repeat(np.arange(8), 5)  # 8 episodes of 5 states
    lat = (rng.normal(size=(8, 100))[episodes] + 0.01 * rng.normal(size=(40, 100)))[sid]
    y = rng.normal(size=8)[episodes][sid]
    assert invariance.linear_probe_r2(lat, y, sid, groups=episodes[sid], alpha=1e-3)["r2"] < 0.1
    assert invariance.linear_probe_r2(lat, y, sid, alpha=1e-3)["r2"] > 0.9  # by states: leaks


def test_linear_probe_chooses_its_penalty_without_seeing_a_held_out_episode():
    """The penalty is chosen as the probe is scored: by held-out episodes. Each state's latent is
    a random 30-d vector, the same under its 3 renderings (as on views whose background is one
    grey), and its target a random number: nothing to learn. A penalty chosen by leaving out one
    row at a time sees every held-out row's twin renderings and picks the smallest, and the
    out-of-fold R^2 falls far below 0 (-1.1 here); chosen by episodes, it is the largest and
    R^2 stays near 0."""
    rng = np.random.default_rng(0)
    sid = np.repeat(np.arange(60), 3)
    episodes = np.repeat(np.arange(10), 6)
    lat = rng.normal(size=(60, 30))[sid]
    y = rng.normal(size=(60, 2))[sid]
    r = invariance.linear_probe_r2(lat, y, sid, groups=episodes[sid])
    assert r["alpha"] == max(invariance.PROBE_ALPHAS) and -0.1 < r["r2"] < 0.05, r
    assert len(r["r2_dims"]) == 2 and np.mean(r["r2_dims"]) == pytest.approx(r["r2"])


def test_link_segments_and_tsne():
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [5.0, 5.0], [6.0, 6.0]])
    ids = np.array([0, 0, 0, 1, 1])
    segs = tsne.link_segments(pts, ids)
    assert segs.shape == (3, 2, 2)  # (3 - 1) + (2 - 1)
    np.testing.assert_array_equal(segs[1], [[0.0, 0.0], [2.0, 2.0]])
    np.testing.assert_array_equal(segs[2], [[5.0, 5.0], [6.0, 6.0]])
    assert tsne.link_segments(pts[:1], ids[:1]).shape == (0, 2, 2)

    obs, sid, _, _ = synthetic(num_states=12, num_backgrounds=2)
    lat = invariance.encode_observations(CornerEncoder(), obs)
    emb = tsne.tsne_embed(lat, seed=0, perplexity=5)
    assert emb.shape == (24, 2) and np.isfinite(emb).all()
    np.testing.assert_allclose(emb, tsne.tsne_embed(lat, seed=0, perplexity=5))  # seeded
    rewards = np.linspace(0, 1, 12)[sid]
    png = tsne.tsne_png([tsne.Panel("a", emb, rewards, sid), tsne.Panel("b", emb[::-1], rewards, sid)], "t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_analyse_latents_uses_per_state_arrays():
    obs, sid, _, pos = synthetic(num_states=16)
    lat = invariance.encode_observations(SquareEncoder(), obs)
    episodes = np.repeat(np.arange(4), 4)
    r = tsne.analyse_latents(lat, sid, pos, episodes)
    assert r["invariance_score"] == 0.0 and r["probe_split"] == "episode"
    assert r["probe_r2"] == pytest.approx(1.0, abs=1e-3)


# --------------------------------------------------------------------------------------------
# With the real environment and training code
# --------------------------------------------------------------------------------------------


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
        states = tsne.collect_states(ZeroPolicy(env.action_dim), env, episodes=1, frame_stack=3, max_states=6)
        assert len(states.stacks) == 6 and all(len(s) == 3 for s in states.stacks)
        assert states.true_states.shape[0] == 6 and states.timeline[0] == 0
        obs, sid, vid = tsne.render_views(env, states, [0, 1])
        assert obs.shape == (12, 9, 84, 84) and obs.dtype == np.uint8
        assert sid.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5] and vid.tolist() == [0, 1] * 6
        assert not np.array_equal(obs[0], obs[1])  # same state, other background
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.rendering
def test_sarl_tsne_on_real_runs(tmp_path: Path, capsys, monkeypatch):
    from conftest import TASK, TINY_IMAGE, tiny_env
    from sarl.config import TrainConfig, apply_overrides
    from sarl.train import train

    runs = []
    for method in ("drq", "sar"):
        cfg = apply_overrides(
            TrainConfig(env=tiny_env(), method=method, seed=1, frames=16),
            ["eval_episodes=1", "save_video=false", "progress=false", "num_threads=1"],
        )
        d = tmp_path / method
        train(cfg, d)
        runs.append(d)
    out = tmp_path / "fig" / "tsne.png"
    parser = argparse.ArgumentParser()
    tsne_cmd.add_arguments(parser)
    argv = [str(d) for d in runs] + [
        "--episodes",
        "1",
        "--videos",
        "2",
        "--max-states",
        "12",
        "--out",
        str(out),
        "--perplexity",
        "5",
    ]
    capsys.readouterr()
    titles: list[str] = []
    draw = tsne_cmd.tsne_png
    monkeypatch.setattr(tsne_cmd, "tsne_png", lambda panels, sup="": titles.append(sup) or draw(panels, sup))
    assert tsne_cmd.run(parser.parse_args(argv)) == 0
    # the figure says which way each number is better
    assert "invariance score: lower is better" in titles[0] and "probe R²: higher is better" in titles[0]
    err = capsys.readouterr().err  # the bars of the (shared) collection and rendering, once
    assert err.count("collect states") >= 1 and "1/1" in err and "24/24" in err  # 12 states x 2
    assert out.read_bytes()[:4] == b"\x89PNG"
    summary = json.loads(out.with_suffix(".json").read_text())
    assert [r["method"] for r in summary["runs"]] == ["drq", "sar"]
    for r, d in zip(summary["runs"], runs, strict=True):
        assert r["num_states"] == 12 and r["num_backgrounds"] == 2 and r["states_from"] == str(runs[0])
        assert 0.0 <= r["invariance_score"] and math.isfinite(r["probe_r2"])
        assert json.loads((d / "invariance.json").read_text())["invariance_score"] == r["invariance_score"]
    with pytest.raises(FileExistsError, match="--force"):
        tsne_cmd.run(parser.parse_args(argv))

    # --panels: the figure draws the SAR run only; both runs get the same numbers as above (same
    # states, same seed), the DrQ entry names no figure, and no run file is rewritten
    before = {d: (d / "invariance.json").read_bytes() for d in runs}
    only = tmp_path / "fig" / "sar_only.png"
    argv_panels = argv[: argv.index("--out")] + ["--out", str(only), "--perplexity", "5"]
    argv_panels += ["--panels", str(runs[1]), "--no-run-files", "--no-progress"]
    capsys.readouterr()
    assert tsne_cmd.run(parser.parse_args(argv_panels)) == 0
    assert "render views" not in capsys.readouterr().err
    again = json.loads(only.with_suffix(".json").read_text())["runs"]
    assert [r["invariance_score"] for r in again] == [r["invariance_score"] for r in summary["runs"]]
    assert [r["probe_r2"] for r in again] == [r["probe_r2"] for r in summary["runs"]]
    assert [r["tsne_png"] for r in again] == [None, only.name]  # the figure beside the JSON
    assert {d: (d / "invariance.json").read_bytes() for d in runs} == before
    # one panel: the figure is narrower than the two-panel one (5.2 in per panel)
    from PIL import Image

    assert Image.open(only).width < Image.open(out).width

    # --states-file: the first call collects (with the first run's policy, as above: the same
    # numbers) and keeps the states; a later call on the SAR run alone loads them instead of
    # collecting with SAR's own policy, so SAR gets its numbers above, and the file is kept
    states_file = tmp_path / "results" / "tsne_states.npz"
    argv_file = argv[: argv.index("--out")] + ["--perplexity", "5", "--no-run-files"]
    argv_file += ["--states-file", str(states_file), "--out", str(tmp_path / "fig" / "file.png")]
    assert tsne_cmd.run(parser.parse_args(argv_file)) == 0
    first = json.loads((tmp_path / "fig" / "file.json").read_text())["runs"]
    assert [r["invariance_score"] for r in first] == [r["invariance_score"] for r in summary["runs"]]
    assert {r["states_from"] for r in first} == {f"{TASK}/drq/seed1"}
    assert {r["states_file"] for r in first} == {"tsne_states.npz"}
    kept = states_file.read_bytes()
    saved = tsne.load_states(states_file)
    assert len(saved.states.stacks) == 12 and len(saved.videos) == 2 and saved.episodes == 1
    assert saved.policy == f"{TASK}/drq/seed1" and saved.env["image_size"] == TINY_IMAGE
    sar_alone = [str(runs[1])] + argv_file[2:]
    sar_alone[sar_alone.index("--episodes") + 1] = "3"  # ignored: the file says how the states were made
    sar_alone[sar_alone.index("--out") + 1] = str(tmp_path / "fig" / "sar_file.png")
    capsys.readouterr()
    assert tsne_cmd.run(parser.parse_args(sar_alone)) == 0
    assert "collect states" not in capsys.readouterr().err
    (r,) = json.loads((tmp_path / "fig" / "sar_file.json").read_text())["runs"]
    assert (r["invariance_score"], r["probe_r2"]) == (first[1]["invariance_score"], first[1]["probe_r2"])
    assert r["states_from"] == f"{TASK}/drq/seed1" and r["episodes"] == 1
    assert states_file.read_bytes() == kept
    # states made on another env config, a file that is no states file, --states own: refused
    saved.env["image_size"] = TINY_IMAGE + 4
    other = tmp_path / "other.npz"
    tsne.save_states(other, saved)
    with pytest.raises(FileExistsError, match="kept"):
        tsne.save_states(other, saved)
    bad = sar_alone[: sar_alone.index("--states-file")] + ["--force", "--states-file", str(other)]
    with pytest.raises(
        ValueError,
        match=rf"another env config \(in the file -> here: image_size: {TINY_IMAGE + 4} -> {TINY_IMAGE}\)",
    ):
        tsne_cmd.run(parser.parse_args(bad))
    other.write_bytes(b"not a states file")
    with pytest.raises(ValueError, match="is not a sarl tsne states file"):
        tsne_cmd.run(parser.parse_args(bad))
    with pytest.raises(ValueError, match="--states shared"):
        tsne_cmd.run(parser.parse_args([*bad, "--states", "own"]))


def test_panels_must_be_among_the_runs_and_distinct(tmp_path: Path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert tsne_cmd._panel_order([a, b], None) == [0, 1]
    assert tsne_cmd._panel_order([a, b], [str(b), str(tmp_path / "x" / ".." / "a")]) == [1, 0]
    with pytest.raises(ValueError, match=r"--panels .*c is not one of the RUN_DIRs"):
        tsne_cmd._panel_order([a, b], [str(tmp_path / "c")])
    with pytest.raises(ValueError, match="twice"):
        tsne_cmd._panel_order([a, b], [str(a), str(a)])
