"""The config as a file: a run's config.json (:func:`config_file_dict`) and back
(:func:`train_config_from_dict`), ``--set`` overrides (:func:`apply_overrides`), and what reading
the committed records needs (fields added or removed since they were written)."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from .env import ENV_CONFIGS, DMCEnvConfig, EnvConfig, env_config_class
from .fields import did_you_mean
from .run import AgentConfig, TrainConfig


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

#: Env fields a DMC task's section held, empty, while one section served both environment
#: families (the records results/anchor_drq_order seeds 4 and 5 and results/encoder_controls hold
#: them): dropped when empty, refused otherwise.
REMOVED_ENV_FIELDS: dict[str, tuple[Any, str]] = {
    name: (None, "a driving setting; the driving task's own are env.backend, env.horizon, ...")
    for name in ("driving_backend", "driving_horizon", "carla_host", "carla_port", "carla_timeout_s")
}


#: Agent fields added after runs were already written, with the behaviour those runs had (their
#: config.json lacks the field): :func:`train_config_from_dict` fills it in, so an old run
#: reports and resumes as what it was, not as the new default.
#: (``actor_head``: ``results/anchor_shared_actor_head``; ``actor_features``: that, ``anchor`` and
#: ``fast_vs_fp32``.)
ADDED_AGENT_FIELDS: dict[str, Any] = {"actor_head": "shared", "actor_features": "critic_pass"}

#: The same for the env section: every run written before these fields existed pasted its
#: backgrounds over the frame and cycled a permutation of the evaluation videos (the records
#: under results/ that predate them: anchor, anchor_drq_order, fast_vs_fp32, sar_vs_drq), and
#: every run written before ``train_video_choice`` alternated its training videos (all the
#: records under results/, sar_vs_drq_100k included).
ADDED_ENV_FIELDS: dict[str, Any] = {
    "compositing": "paste",
    "skybox_size": None,
    "eval_video_choice": "permutation",
    "train_video_choice": "alternate",
}


#: The same for a method's options: SAR runs written before ``update_order`` and
#: ``aux_policy_step`` existed added the loss to the critic's and took one backward, whatever
#: their variant, and chose heads by ``min`` (the reference variant's default before it became
#: ``max``). Without these, a stored reference run would resume in the authors' order.
ADDED_METHOD_OPTIONS: dict[str, dict[str, Any]] = {
    "sar": {"update_order": "one_backward", "aux_policy_step": "skip", "head_select": "min"},
}

#: Layout of a run's config.json (its ``config_format`` key). 2: the config as it ran (every
#: default the task or method decides made concrete, :meth:`~sarl.config.TrainConfig.resolved`).
#: Files without the key (1) hold what was asked: their ``agent.updates_per_step=1`` was then the
#: default, which let the method decide (SAR reference: 2), and reads back as ``None``.
CONFIG_FORMAT = 2


def config_file_dict(cfg: TrainConfig) -> dict[str, Any]:
    """What a run's config.json holds: ``config_format`` (:data:`CONFIG_FORMAT`) and every field."""
    return {"config_format": CONFIG_FORMAT, **to_dict(cfg)}


def train_config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """Inverse of :func:`to_dict` for :class:`TrainConfig` (constructing it checks every field);
    unknown keys and bad values raise ``ValueError``; the env section's ``task`` picks its family
    (:func:`~sarl.config.env.env_config_class`). A removed agent field written by an older
    sarl is dropped when it holds the behaviour kept (:data:`REMOVED_AGENT_FIELDS`); an agent
    section written before a field existed gets that run's behaviour (:data:`ADDED_AGENT_FIELDS`,
    :data:`ADDED_ENV_FIELDS`, :data:`ADDED_METHOD_OPTIONS`)."""
    return _train_config(d, written=True)


def _train_config(d: dict[str, Any], written: bool) -> TrainConfig:
    """:func:`train_config_from_dict`; ``written=False`` for a dict that is no file but the
    current layout with overrides on it (:func:`apply_overrides`): its ``method_options`` hold
    only what was asked, which a file's options missing a later field must not be mistaken for."""
    d = dict(d)
    fmt = d.pop("config_format", 1)
    if fmt not in (1, CONFIG_FORMAT):
        raise ValueError(
            f"config_format {fmt!r} is not one this sarl reads (1 or {CONFIG_FORMAT}): the file was "
            "written by another version of sarl"
        )
    env = env_config_from_dict(d.pop("env", {}))
    agent_d = _drop_removed(d.pop("agent", {}), REMOVED_AGENT_FIELDS, "agent")
    if agent_d:  # a written section (every field): fill in those added after it was written
        agent_d = {**ADDED_AGENT_FIELDS, **agent_d}
    method = d.get("method", TrainConfig.__dataclass_fields__["method"].default)
    options = d.get("method_options")
    if written and isinstance(options, dict) and (options or fmt == 1) and method in ADDED_METHOD_OPTIONS:
        # (format 1 holds only what was asked; format 2 every option, so an empty one is a toy's)
        d["method_options"] = {**ADDED_METHOD_OPTIONS[method], **options}
    if fmt == 1 and agent_d.get("updates_per_step") == 1:
        agent_d["updates_per_step"] = None  # (then the default: the method decided)
    agent = _build(AgentConfig, agent_d, "agent")
    return _build(TrainConfig, {**d, "env": env, "agent": agent}, "train")


def _drop_removed(section: dict[str, Any], removed: dict[str, tuple[Any, str]], where: str) -> dict[str, Any]:
    """``section`` without the ``removed`` fields (:data:`REMOVED_AGENT_FIELDS`,
    :data:`REMOVED_ENV_FIELDS`) that hold their kept value; ``ValueError`` for one that holds another."""
    section = dict(section)
    for name, (kept, why) in removed.items():
        if name in section:
            value = section.pop(name)
            if value != kept:
                raise ValueError(
                    f"{where}.{name}={value!r} is no longer supported ({why}); only "
                    f"{kept!r} is accepted, from config files written before its removal"
                )
    return section


#: A setting of one family whose counterpart in the other has another name.
_OWN_COUNTERPART = {
    "backgrounds": "distractions",
    "distractions": "backgrounds",
    "num_train_videos": "num_train_sceneries",
    "num_train_sceneries": "num_train_videos",
}


def env_config_from_dict(d: dict[str, Any]) -> EnvConfig:
    """The env section ``d`` as its family's config (``task`` picks it; none: the default
    DMC task). A DMC section written before a field existed gets that run's behaviour
    (:data:`ADDED_ENV_FIELDS`); a setting of the other family is an error that says so."""
    cls = env_config_class(d.get("task", DMCEnvConfig.task))
    if d and cls is DMCEnvConfig:  # a written DMC section: fill in fields added since, drop removed ones
        d = {**ADDED_ENV_FIELDS, **_drop_removed(d, REMOVED_ENV_FIELDS, "env")}
    for other in ENV_CONFIGS:
        theirs = sorted(n for n in d if n not in _names(cls) and n in _names(other))
        if theirs and other is not cls:
            family = "a DeepMind Control" if other is DMCEnvConfig else "a driving"
            own = _OWN_COUNTERPART.get(theirs[0])
            raise ValueError(
                f"env.{theirs[0]}={d[theirs[0]]!r} is {family} setting, which the task "
                f"{d.get('task', DMCEnvConfig.task)!r} does not use: drop it"
                + (f" (this task's counterpart: env.{own})" if own else "")
            )
    return _build(cls, d, "env")


def _names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    names = _names(cls)
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(
            f"unknown {where} config field(s) {unknown}; {did_you_mean(unknown[0], names)}"
            f"valid fields: {sorted(names)}"
        )
    return cls(**values)


def apply_overrides(cfg: TrainConfig, overrides: list[str]) -> TrainConfig:
    """Apply ``section.field=value`` overrides (values parsed as JSON, else kept as strings); the
    result is checked as it is built (a bad type or range is an error naming the field). The
    task may change within its family only: the other family's settings differ (start from
    :func:`default_config` of that task).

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
                sections = sorted(k for k, v in node.items() if isinstance(v, dict))
                raise ValueError(
                    f"override {item!r}: {p!r} is not a config section; {did_you_mean(p, sections)}"
                    f"sections: {sections}"
                )
            node = node[p]
        other_family = parts[:-1] == ["env"] and any(parts[-1] in _names(c) for c in ENV_CONFIGS)
        if parts[0] != "method_options" and parts[-1] not in node and not other_family:
            raise ValueError(
                f"override {item!r}: unknown field {parts[-1]!r}; {did_you_mean(parts[-1], node)}"
                f"valid: {sorted(node)}"
            )
        if parts == ["env", "task"] and env_config_class(str(value)) is not env_config_class(node["task"]):
            raise ValueError(
                f"override {item!r} changes the environment family ({node['task']!r} -> {value!r}), "
                "whose settings differ: start from that task's defaults (sarl train --task "
                f"{value}, sarl.config.default_config({value!r}))"
            )
        node[parts[-1]] = value
    return _train_config(d, written=False)
