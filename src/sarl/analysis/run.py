"""``sarl tsne``'s analysis of some runs, as one call: :func:`analyse_runs` loads each run's
agent, collects the states and views (:mod:`sarl.analysis.collect`), measures every encoder on
them (:mod:`sarl.analysis.invariance`), embeds the latents of the runs drawn
(:mod:`sarl.analysis.embedding`) and measures the controls asked for
(:mod:`sarl.analysis.controls`); the result is an :class:`Analysis`, whose runs'
:meth:`RunAnalysis.to_dict` is the record a run's invariance.json holds."""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sarl import rundir
from sarl.analysis.collect import SavedStates, Views, collect_views, env_as_run, load_states
from sarl.analysis.controls import ControlAnalysis, measure_controls
from sarl.analysis.embedding import tsne_embed
from sarl.analysis.invariance import Scores, analyse_latents, encode_observations
from sarl.config import TrainConfig
from sarl.evaluation import checked_env_sets
from sarl.rundir import RunDir, config_diff


@dataclass(frozen=True)
class AnalysisOptions:
    """How :func:`analyse_runs` measures the runs (``sarl tsne``'s options, its defaults).

    Attributes:
        episodes: episodes collected with the policy.
        videos: unseen background videos each state is rendered over (at least 2).
        max_states: states kept, evenly spaced over the episodes.
        states: ``shared``: collected once with the first run's policy, every run measured on
            them (the runs must share their env config); ``own``: each run's policy collects.
        states_file: keeps the shared states: collected and written if absent, else loaded.
        seed: seed of the env, the video choice, the t-SNE and the probe's split.
        perplexity: t-SNE perplexity.
        device: device of the encoders.
        controls: the known-answer controls to measure (:data:`sarl.analysis.controls.CONTROLS`).
        sets: ``env.FIELD=VALUE`` changes of the runs' environment they are measured on.
        progress: progress bars on stderr.

    Raises:
        ValueError: at construction, on options that do not go together.
    """

    episodes: int = 10
    videos: int = 3
    max_states: int = 300
    states: Literal["shared", "own"] = "shared"
    states_file: Path | None = None
    seed: int = 0
    perplexity: float = 30.0
    device: str = "cpu"
    controls: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()
    progress: bool = True

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.max_states < 3:
            raise ValueError("--episodes must be >= 1 and --max-states >= 3")
        if self.controls and self.states != "shared":
            raise ValueError(
                "--controls measures encoders on the shared states: use --states shared (the default)"
            )
        if self.states_file is not None and self.states != "shared":
            raise ValueError("--states-file keeps shared states: use it with --states shared (the default)")


@dataclass(frozen=True)
class Embedding:
    """A run's t-SNE panel: ``points (N, 2)``, one per view, with its state's reward and id."""

    points: np.ndarray
    rewards: np.ndarray
    state_ids: np.ndarray


@dataclass(frozen=True)
class RunAnalysis:
    """One run's result: its encoder on the unseen views.

    Attributes:
        run_dir: the run's directory as given.
        task, method, seed: the run's.
        scores: the invariance score and probe.
        num_states, num_backgrounds, episodes, split: what it was measured on (the unseen split).
        env_overrides: the ``env.FIELD=VALUE`` changes of its environment (none: its own).
        videos: the names of the backgrounds.
        states_from: whose policy collected the states.
        states_file: the name of the states file they were kept in, if any.
        tsne_png: the figure the run is drawn in (None: not drawn).
        created: when it was measured (UTC, ISO 8601).
        embedding: its t-SNE panel when it is drawn (not part of the record).
    """

    run_dir: str
    task: str
    method: str
    seed: int
    scores: Scores
    num_states: int
    num_backgrounds: int
    episodes: int
    split: str
    env_overrides: list[str]
    videos: list[str]
    states_from: str
    states_file: str | None
    tsne_png: str | None
    created: str
    embedding: Embedding | None = field(default=None, compare=False, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The record (a run's invariance.json, an entry of ``<out>.json``'s ``runs``)."""
        return {
            "run_dir": self.run_dir,
            "task": self.task,
            "method": self.method,
            "seed": self.seed,
            **self.scores.to_dict(),
            "num_states": self.num_states,
            "num_backgrounds": self.num_backgrounds,
            "episodes": self.episodes,
            "split": self.split,
            **({"env_overrides": self.env_overrides} if self.env_overrides else {}),
            "videos": self.videos,
            "states_from": self.states_from,
            **({"states_file": self.states_file} if self.states_file is not None else {}),
            "tsne_png": self.tsne_png,
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunAnalysis:
        """Inverse of :meth:`to_dict` (a record as read back from JSON; those of
        ``results/`` included)."""
        return cls(
            run_dir=str(d["run_dir"]),
            task=str(d["task"]),
            method=str(d["method"]),
            seed=int(d["seed"]),
            scores=Scores.from_dict(d),
            num_states=int(d["num_states"]),
            num_backgrounds=int(d["num_backgrounds"]),
            episodes=int(d["episodes"]),
            split=str(d["split"]),
            env_overrides=[str(s) for s in d.get("env_overrides", [])],
            videos=[str(v) for v in d["videos"]],
            states_from=str(d["states_from"]),
            states_file=d.get("states_file"),
            tsne_png=d.get("tsne_png"),
            created=str(d["created"]),
        )


@dataclass(frozen=True)
class Analysis:
    """What :func:`analyse_runs` returns.

    Attributes:
        runs: each run's result, in the order given.
        controls: the controls' rows (none unless asked for).
        panels: the indices into ``runs`` of the runs drawn, in the figure's order (each has
            its ``embedding``).
    """

    runs: list[RunAnalysis]
    controls: list[ControlAnalysis]
    panels: list[int]

    def to_dict(self) -> dict[str, Any]:
        """``{"runs": [record, ...], "controls": [row, ...]}`` (``controls`` only when measured)."""
        controls = [c.to_dict() for c in self.controls]
        return {"runs": [r.to_dict() for r in self.runs], **({"controls": controls} if controls else {})}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Analysis:
        """Inverse of :meth:`to_dict` (no embeddings: the panels are the runs with a figure)."""
        runs = [RunAnalysis.from_dict(r) for r in d["runs"]]
        controls = [ControlAnalysis.from_dict(c) for c in d.get("controls", [])]
        return cls(runs, controls, [i for i, r in enumerate(runs) if r.tsne_png is not None])


def checked_run_dirs(run_dirs: Sequence[str | Path]) -> list[Path]:
    """``run_dirs`` as paths, after checking each is a run directory (FileNotFoundError)."""
    dirs = [Path(d) for d in run_dirs]
    for d in dirs:
        if not RunDir(d).is_run():
            raise FileNotFoundError(f"{d} is not a run directory (no {rundir.CONFIG})")
    return dirs


def panel_order(run_dirs: list[Path], panels: Sequence[str | Path] | None) -> list[int]:
    """Indices into ``run_dirs`` of the runs drawn, in ``panels`` order (``None``: all, as given)."""
    if panels is None:
        return list(range(len(run_dirs)))
    where = {d.resolve(): i for i, d in enumerate(run_dirs)}
    order = []
    for p in panels:
        i = where.get(Path(p).resolve())
        if i is None:
            raise ValueError(
                f"--panels {p} is not one of the RUN_DIRs ({', '.join(map(str, run_dirs))}); "
                "a panel must be a run the command analyses"
            )
        if i in order:
            raise ValueError(f"--panels names {p} twice; give each run once")
        order.append(i)
    return order


def analyse_runs(
    run_dirs: Sequence[str | Path],
    options: AnalysisOptions | None = None,
    panels: Sequence[str | Path] | None = None,
) -> Analysis:
    """Measure the encoders of ``run_dirs`` (``sarl tsne``): each run's invariance score and
    linear probe on the unseen views of its states (:class:`AnalysisOptions`), the t-SNE
    embedding of the runs in ``panels`` (None: every run) and the controls asked for. Writes
    nothing but a states file that ``options.states_file`` names and that does not exist yet.

    Raises:
        FileNotFoundError: a run directory is not one.
        ValueError: options or runs that do not go together (runs of other env configs with
            shared states, a states file of another env config, a run whose unseen split has
            fewer than 2 videos, ...).
    """
    from sarl.build import load_agent
    from sarl.config import apply_overrides

    opts = AnalysisOptions() if options is None else options
    dirs = checked_run_dirs(run_dirs)
    if not dirs:
        raise ValueError("sarl tsne needs at least one run directory")
    order = panel_order(dirs, panels)
    sets = checked_env_sets(list(opts.sets), "sarl tsne")
    loaded: list[tuple[Path, Any, TrainConfig]] = []
    for d in dirs:
        agent, cfg = load_agent(d, device=opts.device)
        loaded.append((d, agent, apply_overrides(cfg, sets)))  # the env it is measured on
    if opts.states == "shared":
        first = env_as_run(loaded[0][2].env)
        for d, _, cfg in loaded[1:]:
            diff = config_diff(first, env_as_run(cfg.env))
            if diff:
                raise ValueError(
                    "--states shared needs runs with the same env config (task, backgrounds, "
                    f"image size...); {loaded[0][0]} -> {d}: {'; '.join(diff)}. Use --states own"
                )

    results = []
    views: Views | None = None
    states_file = opts.states_file
    saved: SavedStates | None = (
        load_states(states_file) if states_file is not None and states_file.exists() else None
    )
    episodes = saved.episodes if saved is not None else opts.episodes
    for i, (d, agent, cfg) in enumerate(loaded):
        if views is None or opts.states == "own":
            views, saved = collect_views(
                cfg,
                agent,
                d,
                episodes=opts.episodes,
                videos=opts.videos,
                max_states=opts.max_states,
                seed=opts.seed,
                controls=opts.controls,
                states_file=states_file,
                saved=saved,
                progress=opts.progress,
            )
        states, sid = views.states, views.state_ids
        latents = encode_observations(agent.encode, views.obs, device=opts.device)
        scores = analyse_latents(latents, sid, states.true_states, states.episodes, seed=opts.seed)
        embedding = None
        if i in order:  # the embedding costs seconds per run: only for the runs drawn
            points = tsne_embed(latents, seed=opts.seed, perplexity=opts.perplexity)
            embedding = Embedding(points, states.rewards[sid], sid)
        results.append(
            RunAnalysis(
                run_dir=str(d),
                task=cfg.env.task,
                method=cfg.method,
                seed=cfg.seed,
                scores=scores,
                num_states=len(states.stacks),
                num_backgrounds=len(views.videos),
                episodes=episodes,
                split="unseen",
                env_overrides=sets,
                videos=views.video_names,
                states_from=views.states_from,
                states_file=states_file.name if states_file is not None else None,
                tsne_png=None,
                created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                embedding=embedding,
            )
        )
    assert views is not None, "at least one run was measured"
    controls = (
        measure_controls(opts.controls, loaded, views, seed=opts.seed, device=opts.device)
        if opts.controls
        else []
    )
    return Analysis(results, controls, order)
