"""Per-task presets: the values the paper's tables give per task (action repeat, ground alpha)
and the driving experiment's (its Table 3), named once for the config, the environments and the
docs (docs/envs.md, docs/driving.md)."""

from __future__ import annotations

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


#: The driving experiment (paper Table 3): action repeat, batch size, seed steps, frames.
DRIVING_ACTION_REPEAT: int = 4
DRIVING_BATCH_SIZE: int = 128
DRIVING_SEED_STEPS: int = 100
DRIVING_FRAMES: int = 400_000
#: Episode horizon in SIMULATOR steps (= environment frames, as the paper's "1000 environmental
#: steps" and its 400,000 training frames count them): 1000 x 0.05 s = 50 s of driving.
DRIVING_HORIZON: int = 1000
#: The driving backends: the embedded highway-env stand-in and a CARLA server.
DRIVING_BACKENDS: tuple[str, ...] = ("highway", "carla")
DEFAULT_CARLA_HOST = "127.0.0.1"
DEFAULT_CARLA_PORT = 2000
DEFAULT_CARLA_TIMEOUT_S = 10.0
#: The stand-in's training sceneries (:data:`sarl.envs.driving.highway.TRAIN_SCENERIES` has them).
NUM_DRIVING_SCENERIES = 3


#: The Distracting Control Suite's difficulty levels, in its order.
DIFFICULTIES: tuple[str, ...] = ("easy", "medium", "hard")

#: Videos of the DAVIS 2017 train split (the Suite trains on its first ``n``, in the split's
#: alphabetical order; hard, on all of them).
DAVIS_TRAIN_SPLIT_SIZE = 60

#: Videos of the DAVIS 2017 validation split (the Suite's evaluation pool).
DAVIS_VALIDATION_SPLIT_SIZE = 30

#: Videos per level: the Suite's ``DIFFICULTY_NUM_VIDEOS``, which it applies to whichever split
#: it loads, the first ``n`` of the train split to train and of the validation split to evaluate
#: (its ``None`` for hard: the whole split).
DIFFICULTY_NUM_VIDEOS: dict[str, int | None] = {"easy": 4, "medium": 8, "hard": None}

#: Camera and colour distraction scale per level: the Suite's ``DIFFICULTY_SCALE``.
DIFFICULTY_SCALE: dict[str, float] = {"easy": 0.1, "medium": 0.2, "hard": 0.3}


def check_difficulty(level: str) -> None:
    """``ValueError`` unless ``level`` is one of the Suite's difficulty levels (:data:`DIFFICULTIES`)."""
    if level not in DIFFICULTIES:
        raise ValueError(f"difficulty {level!r} is not valid; valid: {list(DIFFICULTIES)}")


def difficulty_fields(level: str) -> dict[str, object]:
    """The ``DMCEnvConfig`` fields that the Suite's difficulty ``level`` sets: DAVIS 2017
    backgrounds (training on the first :data:`DIFFICULTY_NUM_VIDEOS` of its train split,
    evaluating on as many of its validation split) and both distraction scales
    (:data:`DIFFICULTY_SCALE`). ``ValueError`` for an unknown level."""
    check_difficulty(level)
    n = DIFFICULTY_NUM_VIDEOS[level]
    scale = DIFFICULTY_SCALE[level]
    return {
        "backgrounds": "davis",
        "num_train_videos": DAVIS_TRAIN_SPLIT_SIZE if n is None else n,
        "num_eval_videos": DAVIS_VALIDATION_SPLIT_SIZE if n is None else n,
        "camera_distraction": scale,
        "color_distraction": scale,
    }
