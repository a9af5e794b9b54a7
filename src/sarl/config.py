"""Configuration: frozen dataclasses with one docstring per field, and per-task presets.

Every hyperparameter of the learner lives here with the paper's value as its default (paper
Table 2; docs/methods/drq.md lists them beside the DrQ paper's). Per-task values (action repeat,
ground alpha) are named presets, not knowledge in someone's head. Every field is type- and
range-checked (:func:`validate`) before a run writes or computes anything.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
from dataclasses import dataclass, field
from typing import Any, Literal


def setting(
    default: Any,
    *,
    at_least: float | None = None,
    above: float | None = None,
    at_most: float | None = None,
    below: float | None = None,
    resumable: bool = False,
) -> Any:
    """A config field declared once: its default, its range (``at_least``/``above`` and
    ``at_most``/``below``; none: any value of its type) and whether a resume may change it. Its
    type and choices are its annotation (``Literal[...]``), its doc the docstring under it:
    validation (:func:`check_fields`), :data:`RANGES`, :data:`RESUMABLE_FIELDS` and
    ``sarl settings`` (docs/config.md) all read them from here."""
    if at_least is not None and above is not None or at_most is not None and below is not None:
        raise ValueError("a range has one lower and one upper bound")
    lo = at_least if at_least is not None else above
    hi = at_most if at_most is not None else below
    meta: dict[str, Any] = {}
    if lo is not None or hi is not None:
        meta["range"] = (lo, hi, above is not None, below is not None)
    if resumable:
        meta["resumable"] = True
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------
# Per-task presets (paper Table 2; docs/envs.md)
# --------------------------------------------------------------------------------------------

#: The paper's six DMC tasks (Table 1), in the paper's order.
PAPER_TASKS: tuple[str, ...] = (
    "ball_in_cup-catch",
    "cartpole-swingup",
    "cheetah-run",
    "reacher-easy",
    "hopper-stand",
    "cartpole-swingup_sparse",
)

#: Action repeat per task (paper Table 2 + common practice for walker/finger).
ACTION_REPEAT: dict[str, int] = {
    "ball_in_cup-catch": 4,
    "cartpole-swingup": 8,
    "cheetah-run": 4,
    "reacher-easy": 4,
    "hopper-stand": 4,
    "cartpole-swingup_sparse": 4,
    "walker-walk": 2,
    "finger-spin": 2,
}

#: Action repeat used for any dm_control task without a preset.
DEFAULT_ACTION_REPEAT = 4

#: Ground-plane alpha as in the Distracting Control Suite (1.0 = opaque floor).
GROUND_ALPHA: dict[str, float] = {"walker": 1.0, "cheetah": 1.0, "reacher": 0.0}
DEFAULT_GROUND_ALPHA = 0.3


def action_repeat_for(task: str) -> int:
    """Preset action repeat of ``task`` (``domain-task``), or :data:`DEFAULT_ACTION_REPEAT`."""
    return ACTION_REPEAT.get(task, DEFAULT_ACTION_REPEAT)


#: The Distracting Control Suite's skybox face, in texels (the largest ``skybox_size`` taken).
SUITE_SKYBOX_SIZE = 800

#: Skybox texels per rendered pixel that :func:`skybox_size_for` gives: the paper's cameras see
#: about 0.4 of the face's width across the image, so 2.4 texels per pixel samples the face
#: about one texel per pixel (measured in docs/envs.md).
SKYBOX_TEXELS_PER_PIXEL = 2.4


def skybox_size_for(image_size: int) -> int:
    """Default skybox face size for ``image_size``: ``SKYBOX_TEXELS_PER_PIXEL * image_size``
    rounded to a multiple of 8, between 16 and :data:`SUITE_SKYBOX_SIZE` (84 px -> 200)."""
    size = 8 * round(SKYBOX_TEXELS_PER_PIXEL * image_size / 8)
    return int(min(SUITE_SKYBOX_SIZE, max(16, size)))


def ground_alpha_for(task: str) -> float:
    """Preset ground-plane alpha of ``task``'s domain, or :data:`DEFAULT_GROUND_ALPHA`."""
    return GROUND_ALPHA.get(task.split("-", 1)[0], DEFAULT_GROUND_ALPHA)


# --------------------------------------------------------------------------------------------
# Config dataclasses
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EnvConfig:
    """The environment: a dm_control task seen from pixels over a distracting background."""

    task: str = "cartpole-swingup"
    """``domain-task`` name of a dm_control suite task (e.g. ``cheetah-run``), or ``driving``."""
    image_size: int = setting(84, at_least=8)
    """Height and width of each rendered frame, in pixels."""
    render_quality: Literal["full", "draft"] = "full"
    """MuJoCo rendering: ``full``, dm_control's images with shadows and floor reflections (what
    the paper's agents see); ``draft``, both off: an agent step about 4x cheaper on a software
    renderer (llvmpipe, 84 px: ~20 against ~82 ms of CPU, docs/envs.md), for tests and smoke
    runs. Draft images differ from the benchmark's: scores of draft runs compare with no
    published number.
    dm_control tasks only (the driving simulator draws its own images)."""
    frame_stack: int = setting(3, at_least=1)
    """Number of consecutive RGB frames stacked along channels (3 -> 9 channels)."""
    action_repeat: int | None = setting(None, at_least=1)
    """Physics steps per agent step; ``None`` takes the task's preset (:data:`ACTION_REPEAT`)."""
    backgrounds: Literal["builtin", "davis", "folder", "none"] = "builtin"
    """Video source behind the agent: generated built-ins, a DAVIS 2017 folder, any folder of
    videos, or ``none`` (plain dm_control rendering)."""
    video_dir: str | None = setting(None, resumable=True)
    """DAVIS root (``davis``) or a folder of mp4s / frame folders (``folder``). For ``davis`` the
    environment variable ``SARL_DAVIS_DIR`` is used when this is unset."""
    num_train_videos: int = setting(2, at_least=1)
    """How many videos the agent trains on (alternated episode by episode)."""
    compositing: Literal["skybox", "paste"] = "skybox"
    """How the background video gets into the image. ``skybox`` (the paper's benchmark, as the
    Distracting Control Suite draws it): each video frame is written into the model's skybox
    texture and MuJoCo renders the scene, so the camera sees part of the frame in perspective
    behind a floor of opacity ``ground_alpha``. ``paste``: the whole frame, upright and
    pixel-aligned, replaces every pixel that the segmentation calls sky, and is blended into
    every plane geom's pixels (floors and reacher's walls) at ``ground_alpha``. docs/envs.md
    shows both."""
    skybox_size: int | None = setting(None, at_least=16, at_most=SUITE_SKYBOX_SIZE)
    """Side of the square skybox texture face, in texels (``compositing='skybox'`` only);
    ``None`` takes :func:`skybox_size_for` the image size (200 at 84 px; the Suite's is 800,
    whose 84-px renders differ from these by 0.9/255 on average, docs/envs.md)."""
    ground_alpha: float | None = setting(None, at_least=0.0, at_most=1.0)
    """Opacity of the floor over the background; ``None`` takes the domain's preset."""
    dynamic: bool = True
    """Play the background video on during an episode (False: one still frame per episode)."""
    video_frames_per_step: int | None = setting(None, at_least=0)
    """Background video frames advanced per agent step; ``None`` takes the action repeat, as the
    paper's code (the Distracting Control Suite moves one frame per physics step and the action
    repeat wraps it). ``1``: one frame per observation."""
    video_direction: Literal["random", "forward"] = "random"
    """Playback direction at each reset: ``random`` (+1 or -1, as the Distracting Control Suite)
    or ``forward``. Either way playback bounces at both ends of the video."""
    video_framing: Literal["stretch", "crop"] = "stretch"
    """How a non-square video frame becomes the square background: ``stretch`` the whole frame
    (the Distracting Control Suite's texture) or ``crop`` its centre square."""
    eval_video_choice: Literal["random", "permutation"] = "random"
    """How each evaluation episode (the ``unseen`` split) picks its video: ``random``, uniformly
    with replacement from the seeded background stream, as the Distracting Control Suite; or
    ``permutation``, a seeded permutation of the videos played in turn (k episodes show k
    different videos). Training episodes alternate over the training videos either way."""
    camera_distraction: float = setting(0.0, at_least=0.0, at_most=1.0)
    """Scale of the Distracting Control Suite's camera distraction (0 = off, 1 = its max)."""
    color_distraction: float = setting(0.0, at_least=0.0, at_most=1.0)
    """Scale of the Distracting Control Suite's colour distraction (0 = off, 1 = its max)."""
    driving_backend: Literal["highway", "carla"] | None = None
    """Driving only: ``highway``, the embedded highway-env stand-in, or ``carla``, a CARLA server;
    ``None`` takes the environment variable ``SARL_DRIVING_BACKEND``, else ``highway``."""
    driving_horizon: int | None = setting(None, at_least=1)
    """Driving only: episode horizon in simulator steps; ``None`` takes ``SARL_DRIVING_HORIZON``,
    else 1000 (the paper's)."""
    carla_host: str | None = setting(None, resumable=True)
    """Driving on CARLA only: the server's host; ``None`` takes ``CARLA_HOST``, else 127.0.0.1."""
    carla_port: int | None = setting(None, at_least=1, at_most=65535, resumable=True)
    """Driving on CARLA only: the server's port; ``None`` takes ``CARLA_PORT``, else 2000."""
    carla_timeout_s: float | None = setting(None, above=0.0, resumable=True)
    """Driving on CARLA only: the client's connection timeout in seconds; ``None`` takes
    ``SARL_CARLA_TIMEOUT``, else 10."""

    @property
    def resolved_action_repeat(self) -> int:
        """The action repeat actually used (explicit value or the task's preset)."""
        return self.action_repeat if self.action_repeat is not None else action_repeat_for(self.task)

    @property
    def resolved_skybox_size(self) -> int:
        """The skybox texture face size actually used (explicit value or :func:`skybox_size_for`)."""
        return self.skybox_size if self.skybox_size is not None else skybox_size_for(self.image_size)

    @property
    def resolved_video_frames_per_step(self) -> int:
        """Video frames per agent step actually used (explicit value or the action repeat)."""
        if self.video_frames_per_step is not None:
            return self.video_frames_per_step
        return self.resolved_action_repeat


@dataclass(frozen=True)
class AgentConfig:
    """SAC from pixels with DrQ augmentation (paper Table 2; docs/methods/drq.md)."""

    feature_dim: int = setting(50, at_least=1)
    """Encoder output size (Linear -> LayerNorm -> tanh)."""
    num_filters: int = setting(32, at_least=1)
    """Filters in each of the encoder's 4 conv layers (3x3, strides 2,1,1,1)."""
    hidden_dim: int = setting(1024, at_least=1)
    """Width of the actor's and each critic head's two hidden layers."""
    lr: float = setting(5e-4, above=0.0)
    """Adam learning rate of encoder, actor and critic."""
    alpha_lr: float = setting(5e-4, above=0.0)
    """Adam learning rate of the temperature."""
    alpha_beta1: float = setting(0.5, at_least=0.0, below=1.0)
    """Adam beta1 of the temperature optimizer."""
    init_temperature: float = setting(0.1, above=0.0)
    """Initial SAC temperature alpha."""
    discount: float = setting(0.99, at_least=0.0, at_most=1.0)
    """Discount gamma."""
    critic_tau: float = setting(0.01, above=0.0, at_most=1.0)
    """EMA rate of the target critic heads."""
    encoder_tau: float = setting(0.05, above=0.0, at_most=1.0)
    """EMA rate of the target encoder."""
    actor_update_freq: int = setting(2, at_least=1)
    """Update actor and temperature every this many updates."""
    critic_target_update_freq: int = setting(2, at_least=1)
    """Update the EMA targets every this many updates."""
    actor_head: Literal["own", "shared"] = "own"
    """What the actor reads: ``own``, the detached conv maps through the actor's own Linear +
    LayerNorm + tanh, trained by the actor loss (DrQ, SAC-AE and the SAR authors' code share the
    convolutions only); ``shared``, the encoder's detached features (Linear, LayerNorm and tanh
    trained by the critic and the objective only; what ``results/anchor_shared_actor_head`` ran)."""
    actor_features: Literal["after_critic_step", "critic_pass"] = "after_critic_step"
    """Which encoder pass the actor step reads: ``after_critic_step``, the first augmentation
    encoded again by the stepped encoder (DrQ's and the SAR authors' order; one more encoder pass
    over the batch on actor updates, +5% per update); ``critic_pass``, the (detached) conv maps and
    features of the critic's own pass, from before the critic step (no extra pass; DrQ-v2 also
    reuses its pre-step conv output, but applies the stepped critic's projection; what the records
    of ``results/anchor``, ``anchor_shared_actor_head`` and ``fast_vs_fp32`` ran).
    tests/test_drq_fidelity.py checks both against DrQ's update written out by hand."""
    log_std_min: float = -5.0
    """Lower bound of the actor's log standard deviation (tanh-squashed into [min, max])."""
    log_std_max: float = 2.0
    """Upper bound of the actor's log standard deviation."""
    batch_size: int = setting(256, at_least=1)
    """Transitions per update."""
    aug_pad: int = setting(4, at_least=0)
    """Random-shift padding (replicate-pad then random crop back to size)."""
    aug_k: int = setting(2, at_least=1)
    """DrQ K: augmentations of the next observation averaged in the critic target."""
    aug_m: int = setting(2, at_least=1)
    """DrQ M: augmentations of the observation averaged in the critic loss."""
    updates_per_step: int | None = setting(None, at_least=1)
    """Gradient updates per agent step after the seed steps; ``None`` takes the method's: 1, and 2
    for SAR's ``reference`` variant (the authors' code; its option ``updates_per_step``). A value
    set here wins over the method's."""
    precision: Literal["fp32", "bf16", "auto"] = "fp32"
    """``fp32`` is exact; ``bf16`` runs the forward passes under bf16 autocast, which only pays
    where the hardware computes bf16 (CPUs with AMX or AVX512-BF16, Ampere and newer GPUs;
    elsewhere it is ~2x slower than fp32); ``auto`` (``--fast``) is ``bf16`` on such hardware and
    ``fp32`` elsewhere, decided when a run starts: its config.json holds the precision it ran."""
    channels_last: bool = False
    """Use the channels_last memory format for the encoder (faster convolutions on CPU)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: environment, agent, method, budget, logging."""

    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment."""
    agent: AgentConfig = field(default_factory=AgentConfig)
    """The learner."""
    method: str = "sar"
    """Representation objective: ``sar``, ``drq`` (none), ``curl``, ``cresp`` or ``dbc``."""
    method_options: dict[str, Any] = field(default_factory=dict)
    """Overrides of the method's own config fields (e.g. ``{"variant": "reference"}``)."""
    seed: int = setting(1, at_least=0)
    """Seed of environment, networks, replay sampling and backgrounds."""
    label: str = setting("", resumable=True)
    """Name of this configuration in reports (``sarl report`` groups runs by it); empty: the
    method's name. E.g. ``drq-fp32`` beside ``drq-fast`` when comparing paths of one method."""
    frames: int = setting(500_000, at_least=1, resumable=True)
    """Environment frames to train for (agent steps x action repeat)."""
    seed_steps: int = setting(1000, at_least=0)
    """Agent steps of uniformly random actions before updates start (driving preset: 100)."""
    eval_every_frames: int = setting(10_000, at_least=1, resumable=True)
    """Evaluate every this many frames (and once at the end)."""
    eval_episodes: int = setting(10, at_least=0, resumable=True)
    """Episodes per evaluation, on the training and on the unseen backgrounds each (0: none)."""
    replay_capacity: int = setting(100_000, at_least=2)
    """Replay capacity in slots (observations: one per transition plus one per episode start,
    :mod:`sarl.replay`)."""
    save_video: bool = setting(True, resumable=True)
    """Save the first episode of each evaluation (per background set) as mp4."""
    checkpoint_every_frames: int = setting(50_000, at_least=1, resumable=True)
    """Write a resumable checkpoint (with the replay buffer) every this many frames, or sooner by
    :attr:`checkpoint_every_minutes` (checkpoints are written at episode ends)."""
    checkpoint_every_minutes: float | None = setting(10.0, at_least=0.0, resumable=True)
    """Also checkpoint at the first episode end after this many minutes of wall time since the
    last checkpoint (``None``: by frames only), so a kill loses at most this much work."""
    device: str = setting("auto", resumable=True)
    """``auto`` (CUDA when present, else CPU), ``cpu``, ``cuda`` or ``cuda:N``."""
    overlap_env: Literal["auto", "on", "off"] = "auto"
    """Step the training environment on its own thread while the update runs (same data order
    as sequential). ``auto``: on with CUDA (the CPU's cores are busy with the update anyway)."""
    num_threads: int | None = setting(None, at_least=1, resumable=True)
    """Torch intra-op threads on CPU; ``None`` leaves torch's default."""
    tensorboard: bool = setting(False, resumable=True)
    """Also log to TensorBoard (needs the ``tensorboard`` extra)."""
    wandb: bool = setting(False, resumable=True)
    """Also log to Weights & Biases (needs the ``wandb`` extra): train.csv's metrics, each
    evaluation, the resolved config and the eval videos. Offline (files under ``RUN_DIR/wandb``)
    unless ``WANDB_MODE`` says otherwise or an API key and the network are there."""
    wandb_project: str = setting("sarl", resumable=True)
    """W&B project; the run's name is its run directory's last three parts (task/method/seedN)."""
    progress: bool = setting(True, resumable=True)
    """Show a progress bar (frames/s, ETA, last eval returns)."""


def default_config(task: str, method: str = "sar", seed: int = 1) -> TrainConfig:
    """The paper's configuration for ``task``: DMC settings (Table 2) for dm_control tasks, the
    CARLA settings (Table 3: action repeat 4, batch 128, 100 seed steps, 400,000 frames) for
    ``driving``. ``sarl train`` and ``sarl sweep`` both start from this."""
    if task == "driving":
        return TrainConfig(
            env=EnvConfig(task=task, action_repeat=4),
            agent=AgentConfig(batch_size=128),
            method=method,
            seed=seed,
            seed_steps=100,
            frames=400_000,
        )
    return TrainConfig(env=EnvConfig(task=task), method=method, seed=seed)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a config dataclass (nested dataclasses become dicts)."""
    return dataclasses.asdict(cfg)


#: AgentConfig fields that were removed, with the one value that still describes what the learner
#: does and why any other is refused. Config files written before a removal hold the field
#: (:func:`to_dict` writes every field): :func:`train_config_from_dict` drops it when it has that
#: value, so old runs still load, report and resume.
REMOVED_AGENT_FIELDS: dict[str, tuple[Any, str]] = {
    "share_encoder_passes": (
        True,
        "the learner always shares its encoder passes; the naive one-pass-per-use baseline "
        "(share_encoder_passes=false) is benchmarks/naive.py's, not a training option",
    ),
}


#: Agent fields added after runs were already written, with the behaviour those runs had (their
#: config.json lacks the field): :func:`train_config_from_dict` fills it in, so an old run
#: reports and resumes as what it was, not as the new default.
#: (``actor_head``: ``results/anchor_shared_actor_head``; ``actor_features``: that, ``anchor`` and
#: ``fast_vs_fp32``.)
ADDED_AGENT_FIELDS: dict[str, Any] = {"actor_head": "shared", "actor_features": "critic_pass"}

#: The same for the env section: every run written before these fields existed pasted its
#: backgrounds over the frame and cycled a permutation of the evaluation videos (the records
#: under results/ that predate them: anchor, anchor_drq_order, fast_vs_fp32, sar_vs_drq).
ADDED_ENV_FIELDS: dict[str, Any] = {
    "compositing": "paste",
    "skybox_size": None,
    "eval_video_choice": "permutation",
}


#: Layout of a run's config.json (its ``config_format`` key). 2: the config as it ran (every
#: default the task or method decides made concrete, ``sarl.objectives.base.resolve_config``).
#: Files without the key (1) hold what was asked: their ``agent.updates_per_step=1`` was then the
#: default, which let the method decide (SAR reference: 2), and reads back as ``None``.
CONFIG_FORMAT = 2


def config_file_dict(cfg: TrainConfig) -> dict[str, Any]:
    """What a run's config.json holds: ``config_format`` (:data:`CONFIG_FORMAT`) and every field."""
    return {"config_format": CONFIG_FORMAT, **to_dict(cfg)}


def train_config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """Inverse of :func:`to_dict` for :class:`TrainConfig`, validated (:func:`validate`);
    unknown keys and bad values raise ``ValueError``. A removed agent field written by an older
    sarl is dropped when it holds the behaviour kept (:data:`REMOVED_AGENT_FIELDS`); an agent
    section written before a field existed gets that run's behaviour (:data:`ADDED_AGENT_FIELDS`,
    :data:`ADDED_ENV_FIELDS`)."""
    d = dict(d)
    fmt = d.pop("config_format", 1)
    if fmt not in (1, CONFIG_FORMAT):
        raise ValueError(
            f"config_format {fmt!r} is not one this sarl reads (1 or {CONFIG_FORMAT}): the file was "
            "written by another version of sarl"
        )
    env_d = d.pop("env", {})
    if env_d and env_d.get("task") != "driving":  # a written DMC section: fill in fields added since
        env_d = {**ADDED_ENV_FIELDS, **env_d}
    env = _build(EnvConfig, env_d, "env")
    agent_d = _drop_removed(d.pop("agent", {}))
    if agent_d:  # a written section (every field): fill in those added after it was written
        agent_d = {**ADDED_AGENT_FIELDS, **agent_d}
    if fmt == 1 and agent_d.get("updates_per_step") == 1:
        agent_d["updates_per_step"] = None  # (then the default: the method decided)
    agent = _build(AgentConfig, agent_d, "agent")
    return validate(_build(TrainConfig, {**d, "env": env, "agent": agent}, "train"))


def _drop_removed(agent: dict[str, Any]) -> dict[str, Any]:
    """``agent`` without the :data:`REMOVED_AGENT_FIELDS` that hold their kept value; ``ValueError``
    for one that holds another."""
    agent = dict(agent)
    for name, (kept, why) in REMOVED_AGENT_FIELDS.items():
        if name in agent:
            value = agent.pop(name)
            if value != kept:
                raise ValueError(
                    f"agent.{name}={value!r} is no longer supported ({why}); only "
                    f"{kept!r} is accepted, from config files written before its removal"
                )
    return agent


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(
            f"unknown {where} config field(s) {unknown}; {did_you_mean(unknown[0], names)}"
            f"valid fields: {sorted(names)}"
        )
    return cls(**values)


def did_you_mean(name: str, valid: Any) -> str:
    """``"did you mean 'a' or 'b'? "`` for the names of ``valid`` closest to ``name``, or ``""``."""
    close = difflib.get_close_matches(name, [str(v) for v in valid], n=3, cutoff=0.6)
    return f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""


def apply_overrides(cfg: TrainConfig, overrides: list[str]) -> TrainConfig:
    """Apply ``section.field=value`` overrides (values parsed as JSON, else kept as strings), and
    validate the result (:func:`validate`: a bad type or range is an error naming the field).

    Examples: ``agent.batch_size=128``, ``env.backgrounds=davis``, ``frames=40000``,
    ``method_options.variant=reference``.
    """
    d = config_file_dict(cfg)  # (the current layout: an updates_per_step=1 here was set)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not of the form key=value (e.g. agent.lr=1e-3)")
        key, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        parts = key.split(".")
        node = d
        for p in parts[:-1]:
            if p not in node or not isinstance(node[p], dict):
                raise ValueError(f"override {item!r}: {p!r} is not a config section")
            node = node[p]
        if parts[0] != "method_options" and parts[-1] not in node:
            raise ValueError(
                f"override {item!r}: unknown field {parts[-1]!r}; {did_you_mean(parts[-1], node)}"
                f"valid: {sorted(node)}"
            )
        node[parts[-1]] = value
    return train_config_from_dict(d)


# --------------------------------------------------------------------------------------------
# Validation: every field's type and range, checked before anything is written or run
# --------------------------------------------------------------------------------------------


#: Every config section with the prefix its fields take in ``--set`` and in :data:`RANGES`.
SECTIONS: tuple[tuple[type, str], ...] = ((TrainConfig, ""), (EnvConfig, "env."), (AgentConfig, "agent."))


def _declared(key: str) -> dict[str, Any]:
    """``{"section.field": its metadata[key]}`` for every field declared with ``key``."""
    fields = ((prefix + f.name, f) for cls, prefix in SECTIONS for f in dataclasses.fields(cls))
    return {name: f.metadata[key] for name, f in fields if key in f.metadata}


#: Allowed ranges, by ``section.field`` (``(lo, hi, lo_open, hi_open)``; None = unbounded), read
#: from the fields' declarations (:func:`setting`). Fields not listed only have their type checked.
RANGES: dict[str, tuple[float | None, float | None, bool, bool]] = _declared("range")

#: The fields a resume may change (declared ``resumable``): they change how long a run goes, how
#: it is watched, where it computes, how often it saves and where its videos are mounted, not the
#: experiment.
RESUMABLE_FIELDS: tuple[str, ...] = tuple(_declared("resumable"))


def check_value(where: str, value: Any, hint: Any) -> Any:
    """``value`` checked against the type ``hint`` (int, float, bool, str, Literal, X | None,
    dict): returns it (an int given for a float becomes a float) or raises ``ValueError`` naming
    ``where``, the value and what is valid."""
    import types
    import typing

    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return check_value(where, value, a)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(
            errors[0]
            if len(errors) == 1
            else f"{where}={value!r}: "
            + "; or ".join(e.split(": ", 1)[-1] for e in errors)
            + (" (or null)" if type(None) in args else "")
        )
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if value not in choices or isinstance(value, bool) != any(isinstance(c, bool) for c in choices):
            raise ValueError(f"{where}={value!r} is not valid; valid: {list(choices)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}={value!r} must be a boolean (true or false)")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}={value!r} must be an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}={value!r} must be a number")
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"{where}={value!r} must be a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}={value!r} must be a string")
        return value
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where}={value!r} must be a mapping of names to values")
        return value
    return value  # other annotations (nested configs) are checked where they are built


def check_range(where: str, value: Any, bounds: tuple[float | None, float | None, bool, bool]) -> None:
    """Raise ``ValueError`` unless ``value`` lies within ``bounds`` (see :data:`RANGES`)."""
    if value is None:
        return
    lo, hi, lo_open, hi_open = bounds
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or (
        hi is not None and (value >= hi if hi_open else value > hi)
    )
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        span = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
        raise ValueError(f"{where}={value!r} is out of range: valid values lie in {span}")


def check_fields(cls: type, values: dict[str, Any], section: str) -> dict[str, Any]:
    """Type- and range-check ``values`` for the dataclass ``cls`` (fields of ``section``)."""
    import typing

    hints = typing.get_type_hints(cls)
    out = dict(values)
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        where = f"{section}.{f.name}" if section else f.name
        out[f.name] = check_value(where, values[f.name], hints[f.name])
        if "range" in f.metadata:
            check_range(where, out[f.name], f.metadata["range"])
    return out


#: Env fields that only driving on a CARLA server reads (the highway stand-in refuses a value).
CARLA_ONLY_ENV_FIELDS: tuple[str, ...] = ("carla_host", "carla_port", "carla_timeout_s")

#: Env fields that only the driving task reads (a DeepMind Control task refuses a value).
DRIVING_ONLY_ENV_FIELDS: tuple[str, ...] = ("driving_backend", "driving_horizon", *CARLA_ONLY_ENV_FIELDS)

#: Env fields that only DeepMind Control tasks read (the driving task refuses other values).
DMC_ONLY_ENV_FIELDS: tuple[str, ...] = (
    "compositing", "skybox_size", "ground_alpha", "video_frames_per_step", "video_direction",
    "video_framing", "eval_video_choice",
)  # fmt: skip


def validate(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with every field checked (types, ranges, choices); raises ``ValueError`` naming the
    field, the value given and what is valid. The method and its options are checked one layer
    up, where the methods live (:func:`sarl.objectives.base.validate_config`)."""
    env = check_fields(EnvConfig, dataclasses.asdict(cfg.env), "env")
    agent = check_fields(AgentConfig, dataclasses.asdict(cfg.agent), "agent")
    top = {
        f.name: getattr(cfg, f.name)
        for f in dataclasses.fields(TrainConfig)
        if f.name not in ("env", "agent")
    }
    top = check_fields(TrainConfig, top, "")
    if env["video_dir"] is not None and env["backgrounds"] not in ("davis", "folder"):
        raise ValueError(
            f"env.video_dir={env['video_dir']!r} is used only by env.backgrounds='davis' (the DAVIS "
            f"root) or 'folder' (a folder of videos), not {env['backgrounds']!r}: drop it or set "
            "env.backgrounds=davis or folder"
        )
    if env["task"] == "driving":
        defaults = EnvConfig()
        for name in DMC_ONLY_ENV_FIELDS:
            if env[name] != getattr(defaults, name):
                raise ValueError(
                    f"env.{name}={env[name]!r} is a DeepMind Control setting, which the driving task "
                    f"does not use: drop it (its default is {getattr(defaults, name)!r})"
                )
        carla = [n for n in CARLA_ONLY_ENV_FIELDS if env[n] is not None]
        if env["driving_backend"] == "highway" and carla:
            raise ValueError(
                f"env.{carla[0]} is a CARLA setting, which env.driving_backend='highway' (the "
                "stand-in) does not use: drop it or set env.driving_backend=carla"
            )
    else:
        for name in DRIVING_ONLY_ENV_FIELDS:
            if env[name] is not None:
                raise ValueError(
                    f"env.{name}={env[name]!r} is a driving setting, which the DeepMind Control task "
                    f"{env['task']!r} does not use: drop it"
                )
    if env["skybox_size"] is not None and env["compositing"] != "skybox":
        raise ValueError(
            f"env.skybox_size={env['skybox_size']} is used only by env.compositing='skybox', not "
            f"{env['compositing']!r}: drop it or set env.compositing=skybox"
        )
    if agent["log_std_min"] >= agent["log_std_max"]:
        raise ValueError(
            f"agent.log_std_min={agent['log_std_min']} must be below agent.log_std_max={agent['log_std_max']}"
        )
    return TrainConfig(env=EnvConfig(**env), agent=AgentConfig(**agent), **top)
