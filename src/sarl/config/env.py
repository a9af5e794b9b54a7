"""The environment's part of the config, one dataclass per environment family, told apart by
``task``: :class:`DMCEnvConfig` for a DeepMind Control task over distracting backgrounds,
:class:`DrivingEnvConfig` for the driving experiment. Each holds only the settings its family
reads; :func:`env_config_class` picks the family of a task name."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, replace
from typing import Any, Final, Literal

from .fields import Section, setting
from .presets import (
    DEFAULT_CARLA_HOST,
    DEFAULT_CARLA_PORT,
    DEFAULT_CARLA_TIMEOUT_S,
    DRIVING_ACTION_REPEAT,
    DRIVING_HORIZON,
    NUM_DRIVING_SCENERIES,
    SUITE_SKYBOX_SIZE,
    action_repeat_for,
    difficulty_fields,
    skybox_size_for,
)

#: The task name of the driving experiment.
DRIVING_TASK: Final = "driving"


@dataclass(frozen=True)
class EnvSection(Section):
    """What every environment family reads: the task, the image, the frame stack, the action
    repeat."""

    prefix = "env."

    task: str = "cartpole-swingup"
    """The task: ``domain-task``, a dm_control suite task (e.g. ``cheetah-run``), or ``driving``."""
    image_size: int = setting(84, at_least=8)
    """Height and width of each rendered frame in pixels (driving: of each of its five cameras)."""
    frame_stack: int = setting(3, at_least=1)
    """Number of consecutive RGB frames stacked along channels (3 -> 9 channels)."""
    action_repeat: int | None = setting(None, at_least=1)
    """Simulator steps per agent step; ``None`` takes the task's preset (:data:`ACTION_REPEAT`,
    driving: 4)."""

    @property
    def resolved_action_repeat(self) -> int:
        """The action repeat actually used (explicit value or the task's preset)."""
        return self.action_repeat if self.action_repeat is not None else action_repeat_for(self.task)

    @property
    def distracting(self) -> bool:
        """Whether the train and unseen splits show different distractions."""
        raise NotImplementedError

    def resolved(self) -> EnvSection:
        """This config with every default the task or the machine decides made concrete: what a
        run's config.json holds."""
        return replace(self, action_repeat=self.resolved_action_repeat)


@dataclass(frozen=True)
class DMCEnvConfig(EnvSection):
    """A dm_control task seen from pixels over a distracting background."""

    render_quality: Literal["full", "draft"] = "full"
    """MuJoCo rendering: ``full``, dm_control's images with shadows and floor reflections (what
    the paper's agents see); ``draft``, both off: an agent step about 4x cheaper on a software
    renderer (llvmpipe, 84 px: ~20 against ~82 ms of CPU, docs/envs.md), for tests and smoke
    runs. Draft images differ from the benchmark's: scores of draft runs compare with no
    published number."""
    backgrounds: Literal["builtin", "davis", "folder", "none"] = "builtin"
    """Video source behind the agent: generated built-ins, a DAVIS 2017 folder, any folder of
    videos, or ``none`` (plain dm_control rendering)."""
    video_dir: str | None = setting(None, resumable=True)
    """DAVIS root (``davis``) or a folder of mp4s / frame folders (``folder``). For ``davis`` the
    environment variable ``SARL_DAVIS_DIR`` is used when this is unset."""
    num_train_videos: int = setting(2, at_least=1)
    """How many videos the agent trains on (``train_video_choice`` picks each episode's)."""
    num_eval_videos: int | None = setting(None, at_least=1)
    """How many of the source's evaluation videos the ``unseen`` split uses, the first ones in
    its order; ``None``: all of them (30 for ``builtin`` and ``davis``)."""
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
    ``None`` takes :func:`skybox_size_for` the image size (200 at 84 px). At the Suite's 800 the
    84-px renders equal the Suite's bit for bit; at 200 they differ from them by 1.7-2.0/255 per
    pixel on average (docs/envs.md)."""
    ground_alpha: float | None = setting(None, at_least=0.0, at_most=1.0)
    """Opacity of the floor over the background; ``None`` takes the domain's preset."""
    dynamic: bool | None = None
    """Play the background video on during an episode (False: one still frame per episode);
    ``None`` plays it, or with ``difficulty`` keeps it still, as the Suite's ``load`` does by
    default (``dynamic=False``)."""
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
    train_video_choice: Literal["random", "alternate"] = "random"
    """How each training episode (the ``train`` split) picks its video: ``random``, uniformly
    with replacement from the seeded background stream, as the Distracting Control Suite draws
    its training videos; or ``alternate``, the training videos in turn (episode ``i`` shows video
    ``i % num_train_videos``)."""
    eval_video_choice: Literal["random", "permutation"] = "random"
    """How each evaluation episode (the ``unseen`` split) picks its video: ``random``, uniformly
    with replacement from the seeded background stream, as the Distracting Control Suite; or
    ``permutation``, a seeded permutation of the videos played in turn (k episodes show k
    different videos)."""
    camera_distraction: float = setting(0.0, at_least=0.0, at_most=1.0)
    """Scale of the Distracting Control Suite's camera distraction (0 = off, 1 = its max)."""
    color_distraction: float = setting(0.0, at_least=0.0, at_most=1.0)
    """Scale of the Distracting Control Suite's colour distraction (0 = off, 1 = its max)."""
    difficulty: Literal["easy", "medium", "hard"] | None = None
    """The Distracting Control Suite's difficulty level, which sets ``backgrounds`` (``davis``),
    ``num_train_videos`` (4, 8, 60), ``num_eval_videos`` (4, 8, 30), ``camera_distraction`` and
    ``color_distraction`` (0.1, 0.2, 0.3) where they hold their defaults, and is an error beside
    another value of one of them (docs/envs.md, "Difficulty levels"). The level trains on the
    first videos of the DAVIS 2017 train split and evaluates on the first of its validation
    split. ``None``: every field as set."""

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

    @property
    def resolved_dynamic(self) -> bool:
        """Whether the video plays (explicit value, else False with a difficulty level, else True)."""
        return self.dynamic if self.dynamic is not None else self.difficulty is None

    @property
    def distracting(self) -> bool:
        """Whether the train and unseen splits show different backgrounds (not ``none``)."""
        return self.backgrounds != "none"

    def resolved(self) -> DMCEnvConfig:
        """:meth:`EnvSection.resolved`, with ``dynamic`` made concrete too."""
        return replace(self, action_repeat=self.resolved_action_repeat, dynamic=self.resolved_dynamic)

    def check_rules(self) -> None:
        """The difficulty level's fields (:meth:`_apply_difficulty`), a DMC task name, and no
        setting that the chosen backgrounds or compositing ignore."""
        self._apply_difficulty()
        if self.task == DRIVING_TASK:
            raise ValueError(
                "env.task='driving' is the driving experiment, whose settings are DrivingEnvConfig's "
                "(sarl.config.default_config('driving'), or sarl train --task driving)"
            )
        if self.video_dir is not None and self.backgrounds not in ("davis", "folder"):
            raise ValueError(
                f"env.video_dir={self.video_dir!r} is used only by env.backgrounds='davis' (the "
                f"DAVIS root) or 'folder' (a folder of videos), not {self.backgrounds!r}: drop it "
                "or set env.backgrounds=davis or folder"
            )
        if self.skybox_size is not None and self.compositing != "skybox":
            raise ValueError(
                f"env.skybox_size={self.skybox_size} is used only by env.compositing='skybox', not "
                f"{self.compositing!r}: drop it or set env.compositing=skybox"
            )

    def _apply_difficulty(self) -> None:
        """Give each field that ``difficulty`` sets (:func:`~sarl.config.presets.difficulty_fields`)
        the level's value where it holds its default; ``ValueError`` where it holds another."""
        if self.difficulty is None:
            return
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for name, value in difficulty_fields(self.difficulty).items():
            mine = getattr(self, name)
            if mine == value:
                continue
            if mine != defaults[name]:
                raise ValueError(
                    f"env.{name}={mine!r} contradicts env.difficulty={self.difficulty!r}, which sets "
                    f"env.{name}={value!r} (the Distracting Control Suite's level): drop env.{name}, "
                    "or drop env.difficulty and set each field yourself"
                )
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class DrivingEnvConfig(EnvSection):
    """The driving experiment: five stitched roof cameras on a highway (docs/driving.md), on the
    embedded highway-env stand-in or on a CARLA server."""

    task: Literal["driving"] = DRIVING_TASK
    """The driving task."""
    distractions: bool = True
    """Drive among the distraction sets (scenery and weather; the ``train`` and ``unseen`` sets
    are disjoint); False: one fixed clear-noon scene for both."""
    dynamic: bool = True
    """The distractions change during an episode (False: fixed for the episode)."""
    num_train_sceneries: int = setting(2, at_least=1, at_most=NUM_DRIVING_SCENERIES)
    """Stand-in only: how many of its training sceneries the agent trains on."""
    backend: Literal["highway", "carla"] | None = None
    """``highway``, the embedded highway-env stand-in, or ``carla``, a CARLA server; ``None``
    takes the environment variable ``SARL_DRIVING_BACKEND``, else ``highway``."""
    horizon: int | None = setting(None, at_least=1)
    """Episode horizon in simulator steps; ``None`` takes ``SARL_DRIVING_HORIZON``, else 1000
    (the paper's)."""
    carla_host: str | None = setting(None, resumable=True)
    """CARLA only: the server's host; ``None`` takes ``CARLA_HOST``, else 127.0.0.1."""
    carla_port: int | None = setting(None, at_least=1, at_most=65535, resumable=True)
    """CARLA only: the server's port; ``None`` takes ``CARLA_PORT``, else 2000."""
    carla_timeout_s: float | None = setting(None, above=0.0, resumable=True)
    """CARLA only: the client's connection timeout in seconds; ``None`` takes
    ``SARL_CARLA_TIMEOUT``, else 10."""

    @property
    def resolved_action_repeat(self) -> int:
        """The action repeat actually used (explicit value or the paper's 4)."""
        return self.action_repeat if self.action_repeat is not None else DRIVING_ACTION_REPEAT

    @property
    def distracting(self) -> bool:
        """Whether the train and unseen splits show different distractions."""
        return self.distractions

    def check_rules(self) -> None:
        """No CARLA setting on the stand-in."""
        carla = [n for n in _CARLA_ENVIRON if getattr(self, n) is not None]
        if self.backend == "highway" and carla:
            raise ValueError(
                f"env.{carla[0]} is a CARLA setting, which env.backend='highway' (the stand-in) "
                "does not use: drop it or set env.backend=carla"
            )

    def resolved(self, environ: dict[str, str] | None = None) -> DrivingEnvConfig:
        """The backend, the horizon and, for CARLA, the server's address and the client's
        timeout made concrete where this config leaves them ``None``: from the environment
        variables ``SARL_DRIVING_BACKEND``, ``SARL_DRIVING_HORIZON``, ``CARLA_HOST``,
        ``CARLA_PORT`` and ``SARL_CARLA_TIMEOUT`` (``environ``, default ``os.environ``), else
        highway, 1000 steps, 127.0.0.1:2000 and 10 s. Each value is checked as the field it fills."""
        env = os.environ if environ is None else environ
        given = {name: self._given_or_environ(name, env) for name in ("backend", "horizon")}
        if given["backend"] == "carla":
            given.update({name: self._given_or_environ(name, env) for name in _CARLA_ENVIRON})
        try:
            return replace(self, action_repeat=self.resolved_action_repeat, **given)
        except ValueError as e:
            raise ValueError(f"{e} (a field left null takes its environment variable's value)") from None

    def _given_or_environ(self, name: str, environ: Any) -> Any:
        mine = getattr(self, name)
        if mine is not None:
            return mine
        var, default, parse, what = _ENVIRON[name]
        text = environ.get(var, "").strip()
        if not text:
            return default
        try:
            return parse(text)
        except ValueError:
            raise ValueError(f"{var}={text!r} is not {what}: it fills env.{name}") from None


#: The CARLA fields and, for each driving field left ``None``, the environment variable that
#: gives it, its default and how its text is read.
_CARLA_ENVIRON = ("carla_host", "carla_port", "carla_timeout_s")
_ENVIRON: dict[str, tuple[str, Any, Any, str]] = {
    "backend": ("SARL_DRIVING_BACKEND", "highway", str.lower, "a backend"),
    "horizon": ("SARL_DRIVING_HORIZON", DRIVING_HORIZON, int, "an integer"),
    "carla_host": ("CARLA_HOST", DEFAULT_CARLA_HOST, str, "a host"),
    "carla_port": ("CARLA_PORT", DEFAULT_CARLA_PORT, int, "an integer"),
    "carla_timeout_s": ("SARL_CARLA_TIMEOUT", DEFAULT_CARLA_TIMEOUT_S, float, "a number"),
}


#: Every environment family's config.
ENV_CONFIGS: tuple[type[EnvSection], ...] = (DMCEnvConfig, DrivingEnvConfig)

#: The environment config: one of :data:`ENV_CONFIGS`.
EnvConfig = DMCEnvConfig | DrivingEnvConfig


def env_config_class(task: str) -> type[EnvSection]:
    """The config class of ``task``'s family: :class:`DrivingEnvConfig` for ``driving``, else
    :class:`DMCEnvConfig`."""
    return DrivingEnvConfig if task == DRIVING_TASK else DMCEnvConfig
