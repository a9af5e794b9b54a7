"""``sarl tsne RUN_DIR [RUN_DIR ...]``: t-SNE of latents over swapped backgrounds (paper Fig. 6).

For each run: play ``--episodes`` episodes with the run's deterministic policy on the UNSEEN
backgrounds, keep (up to ``--max-states``) visited physical states, render every kept state over
``--backgrounds`` different unseen videos (``env.render_stack``, the episode is not disturbed),
encode all renderings with the run's encoder and embed them with t-SNE. One panel per run, side by
side: points coloured by the reward of the state's step, grey segments link the renderings of the
same state (short segments = background-invariant latents). ``--panels`` draws only some of the
runs (e.g. one seed per method) while every run still gets its numbers, from the same states.

By default (``--states shared``) the states are collected ONCE with the first run's policy and
rendered once, and every run encodes the same images, so panels differ only by their encoder (the
paper: "transitions come from the same batch of 4-episode interaction data"); all runs must then
share their environment config. ``--states own`` lets every run collect with its own policy.

``--states-file FILE`` keeps the shared states for later calls: the first call collects them and
writes FILE (:func:`save_states`: the physical states, their timeline, probe targets and rewards,
the backgrounds chosen and the env config, a few hundred kB); every later call loads FILE instead
of collecting, so runs trained and analysed on other days or machines (an experiment committed run
by run as records, the other runs' checkpoints long gone) are measured on the very same states.

Besides the PNG it writes ``<out>.json`` with each run's invariance score and linear-probe R^2
(:mod:`sarl.report.invariance`) and, unless ``--no-run-files``, ``RUN_DIR/invariance.json`` which
``sarl report`` picks up. Existing files are replaced only with ``--force``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sarl.config import ADDED_ENV_FIELDS, DMCEnvConfig, EnvConfig, env_config_from_dict, to_dict
from sarl.envs.capabilities import VideoCounting
from sarl.report.invariance import invariance_score, linear_probe_r2
from sarl.rundir import config_diff, write_atomic

# --------------------------------------------------------------------------------------------
# Numeric parts (arrays in, arrays out)
# --------------------------------------------------------------------------------------------


def tsne_embed(latents: np.ndarray, seed: int = 0, perplexity: float = 30.0) -> np.ndarray:
    """2-D t-SNE embedding of ``latents (N, D)`` -> ``(N, 2)`` (sklearn, PCA init, seeded).

    ``perplexity`` is lowered to ``(N - 1) / 3`` for small N (t-SNE needs perplexity < N).
    """
    from sklearn.manifold import TSNE

    x = np.asarray(latents, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 3:
        raise ValueError(f"t-SNE needs latents (N, D) with N >= 3, got shape {x.shape}")
    perp = float(min(perplexity, max(1.0, (x.shape[0] - 1) / 3.0)))
    tsne = TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed, learning_rate="auto")
    return tsne.fit_transform(x).astype(np.float64)


def link_segments(points: np.ndarray, state_ids: np.ndarray) -> np.ndarray:
    """Segments linking the renderings of each state: ``(M, 2, 2)`` (from, to) x (x, y).

    For a state rendered k times, its first rendering (in row order) is linked to each of the
    other k - 1, so ``M = sum_states (k - 1)``.
    """
    p = np.asarray(points, dtype=np.float64)
    ids = np.asarray(state_ids)
    segs = []
    for s in np.unique(ids):
        rows = np.flatnonzero(ids == s)
        for r in rows[1:]:
            segs.append((p[rows[0]], p[r]))
    return np.array(segs, dtype=np.float64).reshape(-1, 2, 2)


@dataclass
class Panel:
    """One run's panel: ``points (N, 2)``, ``rewards (N,)``, ``state_ids (N,)`` and a title."""

    title: str
    points: np.ndarray
    rewards: np.ndarray
    state_ids: np.ndarray


def tsne_png(panels: Sequence[Panel], suptitle: str = "") -> bytes:
    """Side-by-side scatter panels (viridis by reward: purple low, yellow high) with link segments."""
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from sarl.report.plots import figure_png

    fig = Figure(figsize=(5.2 * len(panels), 4.8))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, p in zip(axes, panels, strict=True):
        segs = link_segments(p.points, p.state_ids)
        if len(segs):
            ax.add_collection(LineCollection(list(segs), colors="0.35", linewidths=0.5, alpha=0.45, zorder=1))
        sc = ax.scatter(
            p.points[:, 0], p.points[:, 1], c=p.rewards, cmap="viridis", s=9, zorder=2, edgecolors="none"
        )
        fig.colorbar(sc, ax=ax, fraction=0.046, pad=0.02, label="reward")
        ax.set_title(p.title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


# --------------------------------------------------------------------------------------------
# Collecting and rendering states (needs an env and an agent)
# --------------------------------------------------------------------------------------------


@dataclass
class States:
    """Visited states of some episodes.

    Attributes:
        stacks: per kept state, the ``frame_stack`` physics states of its observation (oldest first).
        timeline: ``(N,)`` background playback position of the OLDEST frame of each stack: its
            episode step times the env's video frames per step, played from frame 0 forward
            (``env.render_stack``'s ``start_frame``), so every video is shown as far in.
        true_states: ``(N, K)`` ``env.true_state()`` at the state.
        rewards: ``(N,)`` reward of the step taken from the state by the policy.
        episodes: ``(N,)`` episode index.
    """

    stacks: list[list[np.ndarray]]
    timeline: np.ndarray
    true_states: np.ndarray
    rewards: np.ndarray
    episodes: np.ndarray


def collect_states(
    agent: Any,
    env: Any,
    episodes: int,
    frame_stack: int,
    max_states: int | None = None,
    progress: bool = False,
) -> States:
    """Play ``episodes`` episodes with ``agent.act(obs, deterministic=True)``; keep evenly spaced states.

    Each state's stack repeats the episode's first state at its start, as ``env.reset`` does.
    ``progress``: a bar over the episodes (stderr).
    """
    from tqdm.auto import tqdm

    per_step = env.video_frames_per_step if isinstance(env, VideoCounting) else 1
    stacks, timeline, true_states, rewards, eps = [], [], [], [], []
    for ep in tqdm(range(episodes), desc="collect states", unit="episode", disable=not progress):
        obs = env.reset()
        hist = [env.physics_state()]
        t = 0
        while True:
            truth = env.true_state()
            res = env.step(agent.act(obs, deterministic=True))
            stacks.append([hist[max(0, t - k)] for k in range(frame_stack - 1, -1, -1)])
            timeline.append(max(0, t - frame_stack + 1) * per_step)
            true_states.append(truth)
            rewards.append(float(res.reward))
            eps.append(ep)
            hist.append(env.physics_state())
            obs = res.obs
            t += 1
            if res.done:
                break
    idx = np.arange(len(stacks))
    if max_states is not None and len(idx) > max_states:
        idx = np.unique(np.linspace(0, len(stacks) - 1, max_states).round().astype(int))
    return States(
        stacks=[stacks[i] for i in idx],
        timeline=np.asarray(timeline)[idx],
        true_states=np.asarray(true_states, dtype=np.float64)[idx],
        rewards=np.asarray(rewards, dtype=np.float64)[idx],
        episodes=np.asarray(eps)[idx],
    )


def render_views(
    env: Any, states: States, videos: Sequence[int], progress: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render every state over every video: ``(obs (N*V, C, H, W) uint8, state_ids, video_ids)``.

    Rows are state-major: state i over ``videos[0]``, ``videos[1]``, ... ``progress``: a bar over
    the renderings (stderr).
    """
    from tqdm.auto import tqdm

    obs, sid, vid = [], [], []
    with tqdm(
        total=len(states.stacks) * len(videos), desc="render views", unit="view", disable=not progress
    ) as bar:
        for i, (stack, t) in enumerate(zip(states.stacks, states.timeline, strict=True)):
            for v in videos:
                obs.append(env.render_stack(stack, int(v), int(t)))
                sid.append(i)
                vid.append(int(v))
                bar.update()
    return np.stack(obs), np.asarray(sid), np.asarray(vid)


#: Version of the ``--states-file`` format (:func:`save_states`).
STATES_FORMAT = 1


@dataclass
class SavedStates:
    """What ``--states-file`` holds: the shared states and how they were made.

    Attributes:
        states: the collected states.
        videos: indices into the unseen split of the backgrounds each state is rendered over.
        video_names: their names (checked against the env on loading).
        env: the env config (:func:`sarl.config.to_dict`) the states were collected on.
        policy: ``task/method/seed<N>`` of the run whose policy collected them.
        episodes: episodes played to collect them.
    """

    states: States
    videos: list[int]
    video_names: list[str]
    env: dict[str, Any]
    policy: str
    episodes: int


def save_states(path: str | Path, saved: SavedStates) -> None:
    """Write ``saved`` to ``path`` (a compressed ``.npz``, no pickles; atomic: a reader never
    sees half a file). Raises FileExistsError if ``path`` exists: a states file is never
    replaced, since the numbers of every run measured on it depend on it."""
    import io

    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; the states in it are kept (load it, or name another file)")
    s = saved.states
    meta = {
        "format": STATES_FORMAT,
        "env": saved.env,
        "policy": saved.policy,
        "episodes": saved.episodes,
        "video_names": saved.video_names,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        stacks=np.asarray(s.stacks, dtype=np.float64),  # (N, frame_stack, physics state size)
        timeline=np.asarray(s.timeline, dtype=np.int64),
        true_states=np.asarray(s.true_states, dtype=np.float64),
        rewards=np.asarray(s.rewards, dtype=np.float64),
        episodes=np.asarray(s.episodes, dtype=np.int64),
        videos=np.asarray(saved.videos, dtype=np.int64),
        meta=np.array(json.dumps(meta, sort_keys=True)),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, buf.getvalue())


def load_states(path: str | Path) -> SavedStates:
    """Read a file :func:`save_states` wrote. Raises ValueError, naming the file, if it is not
    one (or of another format version)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError) as e:
        if isinstance(e, FileNotFoundError):
            raise
        raise ValueError(f"{path} is not a sarl tsne states file ({type(e).__name__}: {e})") from e
    need = {"stacks", "timeline", "true_states", "rewards", "episodes", "videos"}
    if meta.get("format") != STATES_FORMAT or not need <= set(arrays):
        raise ValueError(
            f"{path} is not a sarl tsne states file of format {STATES_FORMAT} "
            f"(format {meta.get('format')!r}, arrays {sorted(arrays)})"
        )
    states = States(
        stacks=[list(stack) for stack in arrays["stacks"]],
        timeline=arrays["timeline"],
        true_states=arrays["true_states"],
        rewards=arrays["rewards"],
        episodes=arrays["episodes"],
    )
    return SavedStates(
        states=states,
        videos=[int(v) for v in arrays["videos"]],
        video_names=list(meta["video_names"]),
        # A file written before an env field existed holds that run's behaviour for it.
        env={**ADDED_ENV_FIELDS, **meta["env"]},
        policy=str(meta["policy"]),
        episodes=int(meta["episodes"]),
    )


def env_as_run(env: EnvConfig) -> dict[str, Any]:
    """``env`` as a JSON dict with the action repeat it runs (a run's config.json holds the
    concrete value, one written before that ``None`` for the task's preset): what runs and
    states files are compared by."""
    ran = dataclasses.replace(env, action_repeat=env.resolved_action_repeat)
    return json.loads(json.dumps(to_dict(ran)))


def _check_saved_env(path: Path, saved: SavedStates, env_cfg: dict[str, Any], names: Sequence[str]) -> None:
    """The runs' env config and backgrounds must be those the saved states were made on."""
    diff = config_diff(env_as_run(env_config_from_dict(saved.env)), env_cfg)
    if diff:
        raise ValueError(
            f"the states in {path} were collected on another env config (in the file -> here: "
            f"{'; '.join(diff)}); analyse these runs with another --states-file"
        )
    here = [names[v] if 0 <= v < len(names) else None for v in saved.videos]
    if here != saved.video_names:
        raise ValueError(
            f"the backgrounds of {path} ({', '.join(saved.video_names)}) are not this env's "
            f"unseen videos {saved.videos} ({', '.join(map(str, here))}): the background set "
            "changed since the file was written"
        )


def analyse_latents(
    latents: np.ndarray, state_ids: np.ndarray, true_states: np.ndarray, episodes: np.ndarray, seed: int = 0
) -> dict[str, Any]:
    """Invariance score and linear probe of one run's latents (rows as from :func:`render_views`).

    ``true_states`` and ``episodes`` are per STATE (indexed by ``state_ids``).
    """
    inv = invariance_score(latents, state_ids)
    probe = linear_probe_r2(latents, true_states[state_ids], state_ids, groups=episodes[state_ids], seed=seed)
    return {
        "invariance_score": inv["score"],
        "same_state_distance": inv["same_state_distance"],
        "different_state_distance": inv["different_state_distance"],
        "probe_r2": probe["r2"],
        "probe_r2_dims": probe["r2_dims"],
        "probe_split": probe["split"],
        "probe_folds": probe["folds"],
        "probe_alpha": probe["alpha"],
    }


#: The known-answer controls of ``--controls`` (docs/analysis.md, "Does the measure measure?").
CONTROLS: tuple[str, ...] = ("random", "masked", "clean")

#: The grey that ``masked`` puts on every pixel where a background can show.
MASK_VALUE = 128


def masked_views(obs: np.ndarray, state_ids: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """``obs`` (rows as from :func:`render_views`) with every pixel where a background can show
    set to :data:`MASK_VALUE`: ``masks[state, frame]`` (per frame of each state's stack: from
    :func:`control_inputs`) on all three channels of that frame. The renderings of one state are
    then the same image: an input background-invariant by construction."""
    n, c, h, w = obs.shape
    frames = c // 3
    out = obs.copy().reshape(n, frames, 3, h, w)
    m = np.broadcast_to(masks[state_ids][:, :, None], out.shape)
    out[m] = MASK_VALUE
    return out.reshape(n, c, h, w)


def dilate(masks: np.ndarray) -> np.ndarray:
    """``masks`` (``(..., H, W)`` bool) grown by one pixel into its 8 neighbours."""
    h, w = masks.shape[-2:]
    pad = [(0, 0)] * (masks.ndim - 2) + [(1, 1), (1, 1)]
    padded = np.pad(masks, pad)
    grown = np.zeros_like(masks)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grown |= padded[..., 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    return grown


def control_inputs(
    env: Any, env_cfg: EnvConfig, states: States, controls: Sequence[str], seed: int = 0
) -> dict[str, Any]:
    """What the controls need: the background masks of every state's stack on ``env``, grown by
    one pixel over the agent's antialiased edge (``masked``), and every state rendered by the
    same task made with ``backgrounds="none"`` (``env_cfg``, ``env``'s config, with no video;
    ``clean``, ``(N, C, H, W)``): the model's own sky and opaque floor, as a run trained without
    backgrounds sees it. (``env.render_stack(stack, -1, ...)`` is not that: with the skybox
    compositing it keeps the see-through floor.)"""
    out: dict[str, Any] = {}
    if "masked" in controls:
        masks = np.stack([env.background_masks(list(stack)) for stack in states.stacks])
        out["masks"] = dilate(masks)  # the agent's antialiased edge mixes in the background too
    if "clean" in controls:
        from sarl.envs import make_env
        from sarl.envs.dmc import DMCEnv

        if not isinstance(env_cfg, DMCEnvConfig):
            raise ValueError(
                f"the clean control renders a DeepMind Control task's states, not {env_cfg.task}'s"
            )
        clean_cfg = dataclasses.replace(env_cfg, backgrounds="none", video_dir=None)
        clean_env = make_env(clean_cfg, "unseen", seed=seed)
        try:
            if not isinstance(clean_env, DMCEnv):
                raise TypeError(
                    f"make_env gave a {type(clean_env).__name__} for {env_cfg.task}, not a DMCEnv"
                )
            out["clean"] = np.stack([clean_env.render_stack(stack, -1, 0) for stack in states.stacks])
        finally:
            clean_env.close()
    return out
