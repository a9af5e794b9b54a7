"""Configuration: frozen dataclasses with one docstring per field, and per-task presets.

Every hyperparameter of the learner lives here with the paper's value as its default (paper
Table 2; docs/methods/drq.md lists them beside the DrQ paper's). Per-task values (action repeat,
ground alpha) are named presets (:mod:`.presets`), not knowledge in someone's head. Each field is
declared once (:func:`.fields.setting`): its type, default, range or choices, whether a resume
may change it and its doc; constructing a section checks it (:class:`.fields.Section`), so a
config that exists is valid. The environment's part is one dataclass per family (:mod:`.env`);
the run's and the learner's are in :mod:`.run`; each method's options and the registry of
methods in :mod:`.methods` (a run's config checks its method and options when it is built);
config.json and ``--set`` in :mod:`.files`.
"""

from .env import (
    DRIVING_TASK,
    ENV_CONFIGS,
    DMCEnvConfig,
    DrivingEnvConfig,
    EnvConfig,
    EnvSection,
    env_config_class,
)
from .fields import Section, check_fields, check_range, check_value, close_names, did_you_mean, setting
from .files import (
    ADDED_AGENT_FIELDS,
    ADDED_ENV_FIELDS,
    ADDED_METHOD_OPTIONS,
    CONFIG_FORMAT,
    REMOVED_AGENT_FIELDS,
    REMOVED_ENV_FIELDS,
    apply_overrides,
    config_file_dict,
    env_config_from_dict,
    to_dict,
    train_config_from_dict,
)
from .presets import (
    ACTION_REPEAT,
    DEFAULT_ACTION_REPEAT,
    DEFAULT_GROUND_ALPHA,
    GROUND_ALPHA,
    PAPER_TASKS,
    SKYBOX_TEXELS_PER_PIXEL,
    SUITE_SKYBOX_SIZE,
    action_repeat_for,
    ground_alpha_for,
    skybox_size_for,
)
from .run import RANGES, RESUMABLE_FIELDS, SECTIONS, AgentConfig, TrainConfig, default_config

__all__ = [
    "ACTION_REPEAT",
    "ADDED_AGENT_FIELDS",
    "ADDED_ENV_FIELDS",
    "ADDED_METHOD_OPTIONS",
    "CONFIG_FORMAT",
    "DEFAULT_ACTION_REPEAT",
    "DEFAULT_GROUND_ALPHA",
    "DRIVING_TASK",
    "ENV_CONFIGS",
    "GROUND_ALPHA",
    "PAPER_TASKS",
    "RANGES",
    "REMOVED_AGENT_FIELDS",
    "REMOVED_ENV_FIELDS",
    "RESUMABLE_FIELDS",
    "SECTIONS",
    "SKYBOX_TEXELS_PER_PIXEL",
    "SUITE_SKYBOX_SIZE",
    "AgentConfig",
    "DMCEnvConfig",
    "DrivingEnvConfig",
    "EnvConfig",
    "EnvSection",
    "Section",
    "TrainConfig",
    "action_repeat_for",
    "apply_overrides",
    "check_fields",
    "check_range",
    "check_value",
    "close_names",
    "config_file_dict",
    "default_config",
    "did_you_mean",
    "env_config_class",
    "env_config_from_dict",
    "ground_alpha_for",
    "setting",
    "skybox_size_for",
    "to_dict",
    "train_config_from_dict",
]
