"""The objective protocol: what a representation method adds to the one SAC learner.

An objective is a ``torch.nn.Module`` that owns its heads (and, if it wants, its own optimizer
over them), declares what it needs from the replay buffer, gets the learner's modules once
(:meth:`Objective.bind` with :class:`AgentModules`, when the learner is built) and returns
``(loss, metrics)`` given a :class:`~sarl.replay.Batch` and an :class:`UpdateContext` (the
values of one update). The agent adds the loss to the
critic loss so the encoder gets one backward pass, then steps the critic optimizer (encoder +
critic) and each objective's own optimizer; an objective with ``separate_update`` runs instead as
an update of its own after the actor step (its own augmentations, backward and optimizer step).

Adding a method = adding one file to this package with a subclass of :class:`Objective`
decorated with :func:`register`: every module here is imported when the methods are first asked
for, so no list of methods elsewhere needs the new one (the report draws the paper's methods in
the paper's order and any other after them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from sarl.config import AgentConfig, Section, TrainConfig, did_you_mean
from sarl.optim import adam
from sarl.replay import WINDOW_OBS, Batch


@dataclass(frozen=True)
class AgentModules:
    """The learner's modules an objective reads, handed to it once by :meth:`Objective.bind`
    (which the learner calls when it is built). A learner without one of the optional modules
    leaves it ``None``; an objective that needs it says so (:meth:`need`).

    Attributes:
        encoder: the online encoder phi (trainable). ``encoder(obs)``: ``(N, C, H, W)`` uint8 or
            float -> ``(N, feature_dim)`` float.
        actor: the policy. ``actor.sample(h, deterministic) -> (action, log_prob, mean)``; see
            :class:`sarl.nets.Actor`.
        target_encoder: the EMA encoder (no grad; CURL's key encoder, DBC's targets).
        critic: the online critic heads.
        critic_target: the EMA critic heads.
    """

    encoder: nn.Module
    actor: nn.Module | None = None
    target_encoder: nn.Module | None = None
    critic: nn.Module | None = None
    critic_target: nn.Module | None = None

    def need(self, name: str, method: str) -> nn.Module:
        """The module ``name`` (``ValueError`` naming ``method`` when the learner has none)."""
        module = getattr(self, name)
        if module is None:
            raise ValueError(f"{method} needs the learner's {name}: bind(AgentModules({name}=..., ...))")
        return module


@dataclass
class UpdateContext:
    """What the agent hands each objective during one update: the values of this update (the
    learner's modules the objective was given once, :class:`AgentModules`).

    Attributes:
        augment: ``augment(obs) -> obs`` random shift on ``(N, C, H, W)`` uint8.
        features: ``(B, feature_dim)`` = ``encoder(augment(batch.obs))``, the SAME pass that feeds
            the critic loss (with grad). Reuse it rather than encoding ``batch.obs`` again.
        obs_aug: ``(B, C, H, W)`` uint8, the augmented observations that produced ``features``.
        step: the agent's update counter.
        discount: gamma.
        policy_input: ``policy_input(obs)``: what the actor reads from ``(N, C, H, W)`` uint8
            observations (the encoder's features, or its conv maps when the actor has its own
            projection); ``None`` means the encoder.
        features_all: ``(M*B, feature_dim)``, the encoder's features of all M augmented copies
            the critic loss saw, copy-major (rows ``m*B .. m*B + B - 1`` are copy ``m``; copy 0 is
            ``features``), with grad; ``None`` when the caller has only ``features``. Objectives
            that run on several copies of each state read their extra copies here
            (:func:`augmented_copies`).
        maps_all: ``(M*B, filters, h, w)``, the encoder's conv maps of the same M copies, the pass
            ``features_all`` was computed from (with grad); ``None`` when the caller has none.
            Objectives that read the actor's own projection of the maps read them here
            (:func:`augmented_conv_maps`).
        prepared: what :meth:`Objective.prepare` returned for this batch, when the update ran it
            before its steps (``aux_step_batches``); ``None`` otherwise.
    """

    augment: Callable[[torch.Tensor], torch.Tensor]
    features: torch.Tensor
    obs_aug: torch.Tensor
    step: int
    discount: float
    policy_input: Callable[[torch.Tensor], torch.Tensor] | None = None
    features_all: torch.Tensor | None = None
    maps_all: torch.Tensor | None = None
    prepared: Any = None


class Objective(nn.Module):
    """Base class of a representation objective.

    Class attributes a subclass sets:
        name: registry key (``sar``, ``curl``...).
        Config: a frozen dataclass of the method's hyperparameters (docstring per field).
        window_obs: which window observation stacks ``loss`` reads (``seq_obs``,
            ``seq_next_obs``; default both). Each is ``B x T`` stacked frames gathered per update,
            so an objective that reads fewer says so (SAR: ``("seq_obs",)``, CRESP: ``()``).

    Instance attributes the agent reads:
        seq_len: T, the length of the windows it needs from the buffer (1 = transitions only).
            When > 1, ``batch.seq_*`` fields are filled, windows lying wholly inside one episode.
        weight: multiplier of the returned loss in the encoder's total loss.
        separate_update: ``False`` (default): the loss is added to the critic loss on the critic's
            encoder pass (one backward). ``True``: the agent runs the loss as an update of its
            own after the actor step, on fresh augmentations, with its own backward and a step of
            this objective's optimizer only (which must then hold the encoder parameters it
            should train), on the updates :meth:`update_due` allows.
        fresh_batch: with ``separate_update``: the own update reads a batch of its own, the
            second half of what the agent samples (:meth:`sarl.agent.SACAgent.sample` then draws
            ``2 * batch_size`` rows); ``False``: the critic's batch.
        aux_step_batches: ``0`` (default): as ``separate_update`` says. ``n > 0`` (SAR's
            ``update_order="authors"``): each update draws ``n`` batches; :meth:`prepare` runs on
            each before any step, the learner's steps (critic, actor, targets) run on each in
            turn, then an auxiliary step on each in turn: the loss on the critic's augmentations
            of that batch encoded again by the stepped encoder, one backward, the critic's
            optimizer (only the encoder parameters the loss reaches move), the actor's and this
            objective's stepped.
        aux_zero_grads: with ``aux_step_batches``: the auxiliary step gives the actor parameters
            its loss does not reach, and that the actor optimizer has stepped before, a zero
            gradient (Adam then moves them by its moments alone, as torch 1.6's ``zero_grad``
            followed by ``step``); ``False``: they are left alone.
    """

    name: ClassVar[str] = ""
    Config: ClassVar[type] = type(None)
    window_obs: ClassVar[tuple[str, ...]] = WINDOW_OBS
    #: Where the method stands in the paper's tables (reports list methods by it; unranked ones
    #: follow alphabetically), and whether it is the method the report measures against the others
    #: (its "improvement" section).
    table_rank: ClassVar[float] = float("inf")
    headline: ClassVar[bool] = False

    def __init__(self, cfg: Any, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = obs_shape
        self.action_dim = action_dim
        self.feature_dim = feature_dim
        self.seq_len: int = 1
        self.weight: float = 1.0
        self.separate_update: bool = False
        self.fresh_batch: bool = False
        self.aux_step_batches: int = 0
        self.aux_zero_grads: bool = False
        self._agent_modules: AgentModules | None = None  # a plain attribute: the modules stay unregistered

    def bind(self, modules: AgentModules) -> None:
        """Hand the objective the learner's modules, once, when the learner is built (before
        :meth:`make_optimizer`). Override to check or adapt to them (calling this first), e.g.
        SAR's ``reference`` variant sizes its predictor to the actor layer it trains."""
        if self._agent_modules is not None:
            raise RuntimeError(f"{type(self).__name__} is already bound to a learner's modules")
        self._agent_modules = modules

    @property
    def agent_modules(self) -> AgentModules:
        """The learner's modules given by :meth:`bind` (``RuntimeError`` before it)."""
        if self._agent_modules is None:
            raise RuntimeError(
                f"{type(self).__name__} has no learner modules yet: "
                "bind(AgentModules(encoder=..., actor=..., ...)) first"
            )
        return self._agent_modules

    @classmethod
    def agent_overrides_for(cls, cfg: Any) -> dict[str, Any]:
        """The learner fields these options decide (e.g. SAR with ``updates_per_step=2``:
        ``{"updates_per_step": 2}``), for those the user left to the method
        (:data:`METHOD_AGENT_DEFAULTS`, :func:`with_agent_overrides`). Default: none."""
        return {}

    @classmethod
    def window_length_for(cls, cfg: Any) -> int:
        """T, the length of the windows these options make the objective sample (1: transitions
        only): what :func:`validate_config` checks the replay settings against."""
        return 1

    def agent_overrides(self) -> dict[str, Any]:
        """:meth:`agent_overrides_for` this objective's options."""
        return type(self).agent_overrides_for(self.cfg)

    def make_optimizer(self, lr: float) -> torch.optim.Optimizer | None:
        """The optimizer of this objective (:meth:`_optimizer`), once it has the learner's
        modules (:meth:`bind`; ``RuntimeError`` before)."""
        self.agent_modules  # noqa: B018 - raises unless bound
        return self._optimizer(lr)

    def _optimizer(self, lr: float) -> torch.optim.Optimizer | None:
        """The optimizer over this objective's own parameters (``None`` if it has none).
        Override for other parameters (the bound :attr:`agent_modules` are there) or settings."""
        params = [p for p in self.parameters() if p.requires_grad]
        return adam(params, lr=lr) if params else None

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Return the scalar loss (graph reaching ``ctx.features`` / encoder and own heads) and a
        metrics dict of detached 0-d tensors whose keys are relative (``mse`` -> logged as
        ``aux/<name>/mse``). Tensors, not floats: reading a value on a GPU waits for it, so the
        trainer reads them only when it writes a log row."""
        raise NotImplementedError

    def prepare(self, batch: Batch, policy_input: Callable[[torch.Tensor], torch.Tensor]) -> Any:
        """With ``aux_step_batches``: what the objective computes from ``batch`` when it is drawn,
        before any step of the update (SAR: the current policy's action sequences), handed to its
        :meth:`loss` as ``ctx.prepared``. ``policy_input`` as in :class:`UpdateContext`.
        Default: nothing."""
        return None

    def update_due(self, step: int) -> bool:
        """With ``separate_update``: whether the agent's update number ``step`` (0, 1, ...) runs
        this objective's own update. Default: every update."""
        return True

    def after_update(self, ctx: UpdateContext) -> None:
        """Hook after optimizer steps (e.g. momentum updates). Default: nothing."""


def require_windows(batch: Batch, seq_len: int, method: str, *fields: str) -> None:
    """Raise ``ValueError`` unless ``batch`` holds ``seq_len``-step windows with every ``fields``
    (e.g. ``"seq_obs", "seq_reward"``) filled, i.e. came from ``replay.sample_sequences``."""
    if any(getattr(batch, f) is None for f in fields):
        raise ValueError(f"{method} needs T-step windows: sample with replay.sample_sequences(B, {seq_len})")
    if batch.seq_len != seq_len:
        raise ValueError(f"{method} expects windows of T={seq_len} steps, got {batch.seq_len}")


def augmented_copies(ctx: UpdateContext, encoder: nn.Module, obs: torch.Tensor, copies: int) -> torch.Tensor:
    """The features of ``copies`` augmented copies of each state, copy-major: ``(copies*B, F)``.

    Copy 0 is ``ctx.features``; copy ``c >= 1`` is row block ``c`` of ``ctx.features_all`` (the
    agent's one pass over its M augmentations) when it holds that block, else a fresh
    ``encoder(ctx.augment(obs))`` encoded here (with gradient; one extra encoder pass per
    missing copy, e.g. with an own agent that fills only ``features``).

    Args:
        ctx: the update's context.
        encoder: the learner's online encoder (:attr:`AgentModules.encoder`).
        obs: ``(B, C, H, W)`` uint8, the observations ``ctx.features`` were computed from.
        copies: how many copies (>= 1).

    Returns:
        ``(copies*B, F)`` float, ``ctx.features`` itself when ``copies == 1``.
    """
    z = ctx.features
    if copies == 1:
        return z
    b = z.shape[0]
    extra = ctx.features_all
    if extra is not None and (extra.ndim != 2 or extra.shape[0] % b != 0 or extra.shape[1] != z.shape[1]):
        raise ValueError(
            f"ctx.features_all must be (M*B, F) = (M*{b}, {z.shape[1]}), got {tuple(extra.shape)}"
        )
    have = 0 if extra is None else extra.shape[0] // b
    parts = [z]
    for c in range(1, copies):
        if extra is not None and c < have:
            parts.append(extra[c * b : (c + 1) * b])
        else:
            parts.append(encoder(ctx.augment(obs)).to(z.dtype))
    return torch.cat(parts)


def augmented_conv_maps(
    ctx: UpdateContext, encoder: nn.Module, obs: torch.Tensor, copies: int
) -> torch.Tensor:
    """The encoder's conv maps of ``copies`` augmented copies of each state, copy-major:
    ``(copies*B, filters, h, w)``, with gradient.

    Row block ``c`` of ``ctx.maps_all`` (the agent's one pass, the same copies as
    ``ctx.features_all``) when it holds that block; else copy 0 is ``encoder.conv_maps`` of
    ``ctx.obs_aug`` (the observations ``ctx.features`` came from) and copy ``c >= 1`` that of a fresh
    ``ctx.augment(obs)`` (one encoder pass each, as :func:`augmented_copies`).

    Args:
        ctx: the update's context.
        encoder: the learner's online encoder (:attr:`AgentModules.encoder`).
        obs: ``(B, C, H, W)`` uint8, the un-augmented observations.
        copies: how many copies (>= 1).
    """
    b = ctx.features.shape[0]
    maps_all = ctx.maps_all
    have = 0 if maps_all is None else maps_all.shape[0] // b
    parts = []
    for c in range(copies):
        if maps_all is not None and c < have:
            parts.append(maps_all[c * b : (c + 1) * b])
        else:
            conv_maps = getattr(encoder, "conv_maps", None)
            if not callable(conv_maps):
                raise TypeError(f"the encoder ({type(encoder).__name__}) has no conv_maps(obs)")
            parts.append(conv_maps(ctx.obs_aug if c == 0 else ctx.augment(obs)))
    return parts[0] if copies == 1 else torch.cat(parts)


_REGISTRY: dict[str, type[Objective]] = {}


def register(cls: type[Objective]) -> type[Objective]:
    """Class decorator adding an objective to the registry under ``cls.name``. Its ``Config`` must
    be a frozen dataclass extending :class:`sarl.config.Section`, so that building it checks the
    options it declares (:func:`sarl.config.setting`)."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    if not (isinstance(cls.Config, type) and issubclass(cls.Config, Section)):
        raise TypeError(
            f"{cls.__name__}.Config must be a dataclass extending sarl.config.Section (its options "
            "are checked when it is built), e.g. @dataclass(frozen=True) class Config(Section): ..."
        )
    _REGISTRY[cls.name] = cls
    return cls


def method_class(method: str) -> type[Objective]:
    """The registered objective class of ``method`` (``ValueError`` naming the valid ones)."""
    _check_names(method, {})
    if method == "drq":
        raise ValueError("method 'drq' has no objective class (it is the learner alone)")
    return _REGISTRY[method]


def available_methods() -> list[str]:
    """All method names: ``drq`` (no objective) plus the registered objectives."""
    _import_builtin()
    return ["drq", *sorted(_REGISTRY)]


#: Where ``drq`` (the learner without an objective) stands in the paper's tables.
DRQ_TABLE_RANK = 2.0


def method_order() -> list[str]:
    """Every method in the order of the paper's tables (:attr:`Objective.table_rank`; ``drq`` at
    :data:`DRQ_TABLE_RANK`), unranked ones after them alphabetically."""
    _import_builtin()
    ranks = {"drq": DRQ_TABLE_RANK, **{m: cls.table_rank for m, cls in _REGISTRY.items()}}
    return sorted(ranks, key=lambda m: (ranks[m], m))


def headline_method() -> str | None:
    """The method the report measures against the others (:attr:`Objective.headline`), if any."""
    _import_builtin()
    return next((m for m, cls in sorted(_REGISTRY.items()) if cls.headline), None)


def make_objective(
    method: str,
    options: dict[str, Any],
    obs_shape: tuple[int, ...],
    action_dim: int,
    feature_dim: int,
) -> Objective | None:
    """Build the objective of ``method`` with ``options`` overriding its Config defaults.

    Returns ``None`` for ``drq``. Raises ``ValueError`` naming the valid methods / fields.
    """
    _check_names(method, options)
    if method == "drq":
        return None
    cls = _REGISTRY[method]
    return cls(cls.Config(**options), obs_shape, action_dim, feature_dim)


def _check_names(method: str, options: dict[str, Any]) -> None:
    """``ValueError`` for an unknown method or option name, with the closest valid names."""
    _import_builtin()
    if method == "drq":
        if options:
            raise ValueError(f"method 'drq' takes no method options, got {sorted(options)}")
        return
    if method not in _REGISTRY:
        valid = available_methods()
        raise ValueError(f"unknown method {method!r}; {did_you_mean(method, valid)}valid methods: {valid}")
    names = sorted(f.name for f in dataclasses.fields(_REGISTRY[method].Config))
    unknown = sorted(set(options) - set(names))
    if unknown:
        hint = did_you_mean(unknown[0], names)
        raise ValueError(f"unknown option(s) {unknown} for method {method!r}; {hint}valid: {names}")


def check_method_options(method: str, options: dict[str, Any]) -> None:
    """Raise ``ValueError`` unless ``method`` exists and ``options`` are valid for it: known names,
    then the method's ``Config`` built from them (a :class:`sarl.config.Section`: types, ranges and
    the rules between options). Builds no networks."""
    _check_names(method, options)
    if method != "drq":
        _REGISTRY[method].Config(**options)


#: AgentConfig fields whose ``None`` means "the method's": :func:`with_agent_overrides` fills them
#: in with an objective's :meth:`Objective.agent_overrides_for`, else with this value.
METHOD_AGENT_DEFAULTS: dict[str, Any] = {"updates_per_step": 1}


def with_agent_overrides(agent_cfg: AgentConfig, objective: Objective | dict[str, Any] | None) -> AgentConfig:
    """``agent_cfg`` with every field left to the method (``None``, :data:`METHOD_AGENT_DEFAULTS`)
    made concrete: the objective's learner override (:meth:`Objective.agent_overrides`, or such a
    dict; e.g. SAR ``updates_per_step=2``: two updates per step), else the plain default. A value the user
    set is kept, whatever the method prefers."""
    over = objective.agent_overrides() if isinstance(objective, Objective) else dict(objective or {})
    fill = {k: over.get(k, d) for k, d in METHOD_AGENT_DEFAULTS.items() if getattr(agent_cfg, k) is None}
    return dataclasses.replace(agent_cfg, **fill) if fill else agent_cfg


def resolve_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` (validated, :func:`validate_config`) as it runs: the environment's defaults (the
    task's action repeat; driving's backend, horizon and CARLA server,
    :meth:`sarl.config.DrivingEnvConfig.resolved`), every method option (its ``Config`` defaults
    and, for SAR, the variant's) and every learner field the method decides
    (:func:`with_agent_overrides`) made concrete. What a run's config.json holds. Idempotent, so
    a stored config and the one a resume asks for compare field by field after it."""
    options: dict[str, Any] = {}
    over: dict[str, Any] = {}
    if cfg.method != "drq":
        cls = method_class(cfg.method)
        opts = cls.Config(**cfg.method_options)
        opts = opts.resolved() if hasattr(opts, "resolved") else opts  # (SAR: the variant's values)
        options, over = dataclasses.asdict(opts), cls.agent_overrides_for(opts)
    agent = with_agent_overrides(cfg.agent, over)
    return dataclasses.replace(cfg, env=cfg.env.resolved(), agent=agent, method_options=options)


def validate_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with what its construction could not check, checked: the method and its options
    (:func:`check_method_options`) and the rules between them and the run's fields (a config's
    own fields were checked when it was built, :class:`sarl.config.Section`). What ``sarl train``
    and ``sarl sweep`` run before they write or compute anything."""
    check_method_options(cfg.method, dict(cfg.method_options))
    _check_replay_rules(cfg)
    return cfg


def _check_replay_rules(cfg: TrainConfig) -> None:
    """The rules between the learner's replay and the method's windows, refused before a run
    starts rather than at its first update: updates start after ``seed_steps`` agent steps and
    need a window of T transitions inside one episode by then; the buffer holds one when its
    capacity is at least T + frame_stack slots."""
    t = 1
    if cfg.method != "drq":
        cls = method_class(cfg.method)
        t = cls.window_length_for(cls.Config(**cfg.method_options))
    windows = f"windows of T={t} transitions" if t > 1 else "transitions"
    if cfg.seed_steps < t:
        fix = f"; or method_options.seq_len <= {cfg.seed_steps}" if t > 1 and cfg.seed_steps >= 1 else ""
        raise ValueError(
            f"seed_steps={cfg.seed_steps} is too few for {cfg.method}, which samples {windows}: its "
            f"first update, after seed_steps agent steps, needs one in the buffer. Set seed_steps >= {t}{fix}"
        )
    need = t + cfg.env.frame_stack
    if cfg.replay_capacity < need:
        raise ValueError(
            f"replay_capacity={cfg.replay_capacity} is too small for {cfg.method}, which samples {windows} "
            f"of {cfg.env.frame_stack}-frame stacks: it needs at least T + frame_stack = {need} slots"
        )


def _import_builtin() -> None:
    """Import every module of this package: a method's module registers it (:func:`register`),
    so adding a method is adding its file. Kept lazy so base.py has no import cycle."""
    import importlib
    import pkgutil

    import sarl.objectives as package

    for mod in pkgutil.iter_modules(package.__path__):
        importlib.import_module(f"{package.__name__}.{mod.name}")
