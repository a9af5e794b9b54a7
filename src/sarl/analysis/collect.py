"""The states and views ``sarl tsne`` measures encoders on: a run's policy played in its
environment, the visited physical states kept, and each rendered again over several unseen
background videos.

:func:`collect_states` plays episodes with a policy and keeps evenly spaced states;
:func:`render_views` renders every state over every chosen video (the environment's
:class:`~sarl.envs.capabilities.Rerenderable` capability, the episode undisturbed);
:func:`collect_views` does both for one run (or loads the states of a states file, and writes
one) and returns them as :class:`Views`. :func:`save_states` and :func:`load_states` keep states
in a file (``--states-file``), so runs analysed on other days or machines are measured on the
very same states. :func:`control_inputs` renders what the known-answer controls need
(:mod:`sarl.analysis.controls`).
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

from sarl.config import ADDED_ENV_FIELDS, DMCEnvConfig, EnvConfig, TrainConfig, env_config_from_dict, to_dict
from sarl.envs.capabilities import Rerenderable, VideoCounting
from sarl.rundir import config_diff, write_atomic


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
        # A file written before an env field existed holds that run's behaviour for it (the
        # training-only fields, which its env is not compared by, as env_as_run leaves them).
        env={**_without_training_fields(ADDED_ENV_FIELDS), **meta["env"]},
        policy=str(meta["policy"]),
        episodes=int(meta["episodes"]),
    )


#: Env fields that change only the training split's episodes: the analysis renders the unseen
#: split alone, so runs that differ in them are measured on the same views.
TRAINING_ONLY_ENV_FIELDS = ("train_video_choice",)


def env_as_run(env: EnvConfig) -> dict[str, Any]:
    """``env`` as a JSON dict with the action repeat it runs (a run's config.json holds the
    concrete value, one written before that ``None`` for the task's preset), without the
    :data:`TRAINING_ONLY_ENV_FIELDS`: what runs and states files are compared by."""
    ran = dataclasses.replace(env, action_repeat=env.resolved_action_repeat)
    return _without_training_fields(json.loads(json.dumps(to_dict(ran))))


def _without_training_fields(env: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in env.items() if k not in TRAINING_ONLY_ENV_FIELDS}


def check_saved_env(path: Path, saved: SavedStates, env_cfg: dict[str, Any], names: Sequence[str]) -> None:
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


def pick_videos(env: Any, n: int, seed: int) -> list[int]:
    """``n`` of ``env``'s videos (indices into its split, sorted), drawn with ``seed``; all of
    them when it has fewer. Raises ValueError when it has fewer than 2, or ``n < 2``."""
    nv = env.num_videos if isinstance(env, VideoCounting) else 0
    if nv < 2:
        raise ValueError(
            f"the unseen split has {nv} background video(s); the analysis needs at least 2 "
            "(use backgrounds builtin/davis/folder, not none; a run trained without backgrounds is "
            "measured over the built-in videos with --set env.backgrounds=builtin --no-run-files)"
        )
    if n < 2:
        raise ValueError("--videos must be >= 2 (renderings of a state over different backgrounds)")
    rng = np.random.default_rng(seed)
    return sorted(int(v) for v in rng.choice(nv, size=min(n, nv), replace=False))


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


@dataclass
class Views:
    """The states an analysis measures encoders on, and their renderings.

    Attributes:
        states: the states.
        obs: ``(N * V, C, H, W)`` uint8, every state over every video (:func:`render_views`).
        state_ids: ``(N * V,)``, the state of each row.
        videos: the videos' indices into the unseen split.
        video_names: their names.
        states_from: whose policy collected the states: the run directory, or a states file's
            ``task/method/seed<N>``.
        control_inputs: what the controls asked for need (:func:`control_inputs`).
    """

    states: States
    obs: np.ndarray
    state_ids: np.ndarray
    videos: list[int]
    video_names: list[str]
    states_from: str
    control_inputs: dict[str, Any]


def collect_views(
    cfg: TrainConfig,
    agent: Any,
    run_dir: Path,
    *,
    episodes: int,
    videos: int,
    max_states: int | None,
    seed: int,
    controls: Sequence[str] = (),
    states_file: Path | None = None,
    saved: SavedStates | None = None,
    progress: bool = False,
) -> tuple[Views, SavedStates | None]:
    """``(views, saved)`` on ``cfg``'s environment made on the unseen split with ``seed``: the
    states (``saved``'s, else collected with ``agent``'s policy over ``episodes`` episodes, at
    most ``max_states`` of them, and, with a ``states_file``, written to it: then ``saved`` is
    what it holds), rendered over ``videos`` unseen backgrounds (:func:`pick_videos`), and the
    inputs of the ``controls``."""
    from sarl.envs import make_env

    env = make_env(cfg.env, "unseen", seed=seed)
    try:
        names = list(env.video_names) if isinstance(env, VideoCounting) else []
        env_cfg = env_as_run(cfg.env)  # as a file would hold it
        if saved is not None:
            assert states_file is not None, "saved states come from a states file"
            check_saved_env(states_file, saved, env_cfg, names)
            chosen = saved.videos
        else:
            chosen = pick_videos(env, videos, seed)
        if not isinstance(env, Rerenderable):
            raise ValueError(
                f"{cfg.env.task}'s environment ({type(env).__name__}) cannot render a stored state "
                "again (sarl.envs.capabilities.Rerenderable): the analysis needs that"
            )
        if saved is not None:
            states = saved.states
        else:
            states = collect_states(agent, env, episodes, cfg.env.frame_stack, max_states, progress)
        obs, sid, _ = render_views(env, states, chosen, progress)
        extras = control_inputs(env, cfg.env, states, controls, seed)
        policy_run = saved.policy if saved is not None else str(run_dir)
        if states_file is not None and saved is None:
            policy_run = f"{cfg.env.task}/{cfg.method}/seed{cfg.seed}"
            saved = SavedStates(states, chosen, [names[v] for v in chosen], env_cfg, policy_run, episodes)
            save_states(states_file, saved)
        named = [names[v] for v in chosen]
        return Views(states, obs, sid, chosen, named, policy_run, extras), saved
    finally:
        env.close()
