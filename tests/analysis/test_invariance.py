"""The invariance score, the linear probe and the encoding of views (sarl.analysis.invariance),
on hand-made encoders and hand-computed values (tests/helpers/views.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from helpers.views import CornerEncoder, SquareEncoder, synthetic
from sarl.analysis import invariance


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


def test_analyse_latents_uses_per_state_arrays():
    obs, sid, _, pos = synthetic(num_states=16)
    lat = invariance.encode_observations(SquareEncoder(), obs)
    episodes = np.repeat(np.arange(4), 4)
    r = invariance.analyse_latents(lat, sid, pos, episodes)
    assert r.invariance_score == 0.0 and r.probe_split == "episode" and r.probe_folds == 4
    assert r.probe_r2 == pytest.approx(1.0, abs=1e-3) and len(r.probe_r2_dims) == 2
    # as a record holds them: every score under its name, a NaN written as null read back as NaN
    d = r.to_dict()
    assert list(d) == [
        "invariance_score", "same_state_distance", "different_state_distance",
        "probe_r2", "probe_r2_dims", "probe_split", "probe_folds", "probe_alpha",
    ]  # fmt: skip
    assert invariance.Scores.from_dict(json.loads(json.dumps(d))) == r
    nan = invariance.Scores.from_dict({**d, "invariance_score": None})
    assert math.isnan(nan.invariance_score) and nan.probe_r2 == r.probe_r2
