"""The objective protocol: what a representation method adds to the one SAC learner.

An objective is a ``torch.nn.Module`` that owns its heads (and, if it wants, its own optimizer
over them), declares what it needs from the replay buffer, gets the learner's modules once
(:meth:`Objective.bind` with :class:`AgentModules`, when the learner is built) and returns
``(loss, metrics)`` given a :class:`~sarl.replay.Batch` and an :class:`UpdateContext` (the
values of one update). The agent adds the loss to the
critic loss so the encoder gets one backward pass, then steps the critic optimizer (encoder +
critic) and each objective's own optimizer; an objective with ``separate_update`` runs instead as
an update of its own after the actor step (its own augmentations, backward and optimizer step).

Adding a method = adding its options' file to :mod:`sarl.config.methods` (its settings, which
declare it without torch) and its objective's file to this package, a subclass of
:class:`Objective` decorated with :func:`register`: the modules of both packages are imported
when the methods are first asked for, so no list of methods elsewhere needs the new one (the
report draws the paper's methods in the paper's order and any other after them). A method of
one's own, in a module outside sarl, is declared by :func:`register` when that module is
imported.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from sarl.config import Section, methods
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
        Config: a frozen dataclass of the method's hyperparameters (docstring per field), a
            :class:`sarl.config.Section` (a built-in method's: its options in
            :mod:`sarl.config.methods`; a :class:`sarl.config.methods.MethodOptions` also says
            its window length and the learner fields it decides).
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
    #: A method of one's own: where it stands in the paper's tables (reports list methods by it;
    #: unranked ones follow alphabetically), and whether it is the method the report measures
    #: against the others (its "improvement" section); :func:`register` declares them. A built-in
    #: method declares them with its options (:class:`sarl.config.methods.MethodSpec`).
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

    def agent_overrides(self) -> dict[str, Any]:
        """The learner fields this objective's options decide
        (:meth:`sarl.config.methods.MethodOptions.agent_overrides`, e.g. SAR with
        ``updates_per_step=2``: ``{"updates_per_step": 2}``), for those the user left to the
        method (:meth:`sarl.config.AgentConfig.with_method_defaults`). Default: none."""
        return methods.agent_overrides(self.cfg)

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
    options it declares (:func:`sarl.config.setting`). A built-in method's options are declared
    with its settings (:mod:`sarl.config.methods`); a method of one's own is declared here, from
    its class (its ``Config``, :attr:`Objective.table_rank` and :attr:`Objective.headline`), so a
    config naming it is valid once its module is imported."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    if not (isinstance(cls.Config, type) and issubclass(cls.Config, Section)):
        raise TypeError(
            f"{cls.__name__}.Config must be a dataclass extending sarl.config.Section (its options "
            "are checked when it is built), e.g. @dataclass(frozen=True) class Config(Section): ..."
        )
    spec = methods.declared(cls.name)
    if spec is None or spec.options is not cls.Config:
        methods.declare(methods.MethodSpec(cls.name, cls.Config, cls.table_rank, cls.headline))
    _REGISTRY[cls.name] = cls
    return cls


def method_class(method: str) -> type[Objective]:
    """The registered objective class of ``method`` (``ValueError`` naming the valid ones)."""
    if method == methods.DRQ:
        raise ValueError("method 'drq' has no objective class (it is the learner alone)")
    methods.method_spec(method)  # (an unknown name: ValueError with the valid ones)
    _import_builtin()
    if method not in _REGISTRY:
        raise ValueError(f"method {method!r} declares its options but no objective registers it")
    return _REGISTRY[method]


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
    opts = methods.method_options(method, options)
    if opts is None:
        return None
    return method_class(method)(opts, obs_shape, action_dim, feature_dim)


def _import_builtin() -> None:
    """Every module of this package imported (:func:`sarl.config.methods.import_modules`): a
    method's module registers it (:func:`register`), so adding a method's objective is adding
    its file. Called when the objectives are first asked for, so base.py has no import cycle."""
    methods.import_modules("sarl.objectives")
