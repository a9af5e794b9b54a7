"""DeepMind Control suite tasks from pixels, over distracting natural-video backgrounds.

:class:`DMCEnv` implements :class:`sarl.envs.base.PixelEnv` as
``FrameStack(ActionRepeat(DMCSimulator))`` (:mod:`sarl.envs.wrappers`). :class:`DMCSimulator` is
the task itself: one dm_control step per ``sim_step`` (no rendering), and once per agent step
(``end_step``) the background video advances and the ONE render is composited over the current
background video frame (:mod:`sarl.envs.distract`). So one agent step runs ``action_repeat``
dm_control steps (rewards summed) and renders once at the end (dm_control's ``pixels.Wrapper``
would render on every physics step); the frame is pushed onto a stack of ``frame_stack`` frames,
channels first.

Backgrounds (``DMCEnvConfig.compositing``): ``skybox``, the paper's benchmark, writes the video frame
into the model's skybox texture and lets MuJoCo render it behind a see-through floor
(:mod:`sarl.envs.skybox`, as the Distracting Control Suite); ``paste`` lays the whole frame over
the pixels that a segmentation render calls sky or plane (:mod:`sarl.envs.distract`).

Background playback follows the paper's code (the Distracting Control Suite inside an outer
action repeat): each reset picks a start frame and a direction (+1/-1), the video moves
``DMCEnvConfig.video_frames_per_step`` frames per agent step (default: the action repeat, i.e. one
per physics step) and bounces at both ends (:func:`sarl.envs.video.advance`).

Seeds: one integer seed is split (``numpy.random.SeedSequence``) into independent streams for
the task's physics randomness (initial states), the background schedule (which video, start
frame) and the colour/camera distractions, so changing e.g. the background source never changes
the physics of an episode.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from sarl.config import DMCEnvConfig, did_you_mean, ground_alpha_for
from sarl.envs.backgrounds import load_videos
from sarl.envs.base import check_split
from sarl.envs.capabilities import Rerenderable, Reseedable, ResetInfo, Resumable, VideoCounting
from sarl.envs.distract import CameraDistraction, ColorDistraction, Compositor
from sarl.envs.rendering import DEBIAN_PACKAGES, ensure_gl_backend
from sarl.envs.skybox import SkyboxBackground
from sarl.envs.video import Video, advance
from sarl.envs.wrappers import ActionRepeat, FrameStack, SimStep
from sarl.errors import SetupError

#: Physics (dm_control) steps per episode; the suite's tasks all last 1000 control steps.
EPISODE_PHYSICS_STEPS = 1000


def camera_id_for(domain: str) -> int:
    """The rendered camera (DrQ convention): 2 for quadruped, else 0."""
    return 2 if domain == "quadruped" else 0


def split_task(task: str) -> tuple[str, str]:
    """``domain-task`` -> ``(domain, task)``; raises ValueError (see :func:`check_task`) if unknown."""
    check_task(task, allow_driving=False)
    domain, name = task.split("-", 1)
    return domain, name


def check_task(task: str, allow_driving: bool = True) -> None:
    """Raise ``ValueError`` unless ``task`` is a dm_control suite task (``domain-task``) or, with
    ``allow_driving``, ``driving``; the message names the closest valid tasks first."""
    valid = valid_dmc_tasks() + (["driving"] if allow_driving else [])
    if task in valid:
        return
    hint = did_you_mean(task, valid)
    raise ValueError(f"unknown task {task!r}; {hint}valid tasks ({len(valid)}): {', '.join(valid)}")


def valid_dmc_tasks() -> list[str]:
    """The 8 preset tasks first, then every other dm_control suite task, as ``domain-task``."""
    from sarl.config import ACTION_REPEAT

    ensure_gl_backend()
    from dm_control import suite

    presets = list(ACTION_REPEAT)
    rest = [f"{d}-{t}" for d, t in suite.ALL_TASKS if f"{d}-{t}" not in ACTION_REPEAT]
    return presets + rest


class DMCEnv(FrameStack, Resumable, Reseedable, ResetInfo, VideoCounting, Rerenderable):
    """A dm_control task seen from pixels, over a distracting background:
    ``FrameStack(ActionRepeat(DMCSimulator(cfg, split, seed), action_repeat), frame_stack)``.
    It declares every capability of :mod:`sarl.envs.capabilities`, each its simulator's.

    Args:
        cfg: the environment config (task, image size, stack, repeat, backgrounds, ...).
        split: ``train`` (the training videos) or ``unseen`` (the evaluation videos); each
            episode's video is drawn at random or taken in turn (``train_video_choice``,
            ``eval_video_choice``).
        seed: seeds physics, background schedule and distractions (independent streams).

    Attributes:
        obs_shape: ``(3 * frame_stack, S, S)``.
        action_repeat: physics steps per agent step.
        frame_stack: frames per observation.
        simulator: the :class:`DMCSimulator`. Its other attributes (``action_dim``, ``physics``,
            ...) read through the wrappers: ``env.physics`` is ``env.simulator.physics``.
    """

    def __init__(self, cfg: DMCEnvConfig, split: Literal["train", "unseen"] = "train", seed: int = 0) -> None:
        self.simulator = DMCSimulator(cfg, split, seed)  # checks cfg first
        super().__init__(ActionRepeat(self.simulator, cfg.resolved_action_repeat), cfg.frame_stack)

    # The capabilities (sarl.envs.capabilities), the simulator's.

    def rng_state(self) -> dict[str, Any]:
        """:meth:`DMCSimulator.rng_state`."""
        return self.simulator.rng_state()

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """:meth:`DMCSimulator.set_rng_state`."""
        self.simulator.set_rng_state(state)

    def reseed(self, seed: int) -> None:
        """:meth:`DMCSimulator.reseed`."""
        self.simulator.reseed(seed)

    @property
    def last_info(self) -> dict[str, Any]:
        """:attr:`DMCSimulator.last_info`."""
        return self.simulator.last_info

    @property
    def num_videos(self) -> int:
        """:attr:`DMCSimulator.num_videos`."""
        return self.simulator.num_videos

    @property
    def video_names(self) -> list[str]:
        """:attr:`DMCSimulator.video_names`."""
        return self.simulator.video_names

    @property
    def video_frames_per_step(self) -> int:
        """:attr:`DMCSimulator.video_frames_per_step`."""
        return self.simulator.video_frames_per_step

    def physics_state(self) -> np.ndarray:
        """:meth:`DMCSimulator.physics_state`."""
        return self.simulator.physics_state()

    def true_state(self) -> np.ndarray:
        """:meth:`DMCSimulator.true_state`."""
        return self.simulator.true_state()

    def render_stack(
        self, states: list[np.ndarray], video: int, start_frame: int, direction: int = 1
    ) -> np.ndarray:
        """:meth:`DMCSimulator.render_stack`."""
        return self.simulator.render_stack(states, video, start_frame, direction)

    def background_masks(self, states: list[np.ndarray]) -> np.ndarray:
        """:meth:`DMCSimulator.background_masks`."""
        return self.simulator.background_masks(states)


class DMCSimulator:
    """A dm_control task and its distractions, one physics step at a time (a
    :class:`~sarl.envs.wrappers.Simulator`; :class:`DMCEnv` wraps it).

    Args:
        cfg, split, seed: as for :class:`DMCEnv`.

    Attributes:
        frame_shape: ``(S, S, 3)``, the rendered frame.
        action_dim: size of the action vector (actions are float32 in [-1, 1]).
        frame_stack: stacked frames per observation (what :meth:`render_stack` renders).
        video_frames_per_step: background frames advanced per agent step.
        render_count: colour renders of agent steps and resets.
        task, domain, camera_id, split, ground_alpha, physics, physics_seed: as resolved from ``cfg``.
    """

    def __init__(self, cfg: DMCEnvConfig, split: Literal["train", "unseen"] = "train", seed: int = 0) -> None:
        if not isinstance(cfg, DMCEnvConfig):  # (its fields were checked when it was built)
            raise ValueError(f"a DMC environment needs a DMCEnvConfig, got {type(cfg).__name__}")
        check_split(split)
        self.cfg = cfg
        self.task = cfg.task
        self.domain, task_name = split_task(cfg.task)
        self.split = split
        self.seed = int(seed)
        self.image_size = int(cfg.image_size)
        self.frame_stack = int(cfg.frame_stack)
        alpha = cfg.ground_alpha if cfg.ground_alpha is not None else ground_alpha_for(cfg.task)
        self.ground_alpha = float(alpha)
        self.camera_id = camera_id_for(self.domain)
        self.video_frames_per_step = int(cfg.resolved_video_frames_per_step)
        self.frame_shape: tuple[int, int, int] = (self.image_size, self.image_size, 3)
        self.compositing = cfg.compositing
        # The skybox shows frames at the texture's size, resized as the Suite resizes them into
        # its texture; the paste at the image's, antialiased.
        skybox = self.compositing == "skybox"
        video_size = cfg.resolved_skybox_size if skybox else self.image_size

        # Videos first: a missing DAVIS folder should fail before the (slower) MuJoCo set-up.
        self._videos: list[Video] = load_videos(
            cfg.backgrounds,
            split,
            video_size,
            video_dir=cfg.video_dir,
            num_train_videos=cfg.num_train_videos,
            num_eval_videos=cfg.num_eval_videos,
            framing=cfg.video_framing,
            resize="bilinear" if skybox else "antialiased",
        )

        physics_seed, self._bg_seed, self._distract_seed = self._split_seed(self.seed)
        self.physics_seed = physics_seed  # the task's ``random`` (a plain suite.load with it matches)
        self._load_task(task_name)
        self.render_count = 0  # colour renders (one per reset and one per agent step)
        self._init_streams()
        self._closed = False

    def _load_task(self, task_name: str) -> None:
        """The dm_control task, its action bounds, the persistent camera and the distractions."""
        ensure_gl_backend()
        import mujoco
        from dm_control import suite
        from dm_control.mujoco import engine

        self._mujoco = mujoco
        self._env = suite.load(self.domain, task_name, task_kwargs={"random": self.physics_seed})
        self.physics = self._env.physics
        spec = self._env.action_spec()
        self.action_dim = int(spec.shape[0])
        lo, hi = np.asarray(spec.minimum, np.float64), np.asarray(spec.maximum, np.float64)
        # Most suite tasks already act in [-1, 1]; quadruped's bounds reach 1.1 and are mapped
        # affinely. Unbounded (lqr, +-1e10) actions pass through unscaled.
        unit = bool(np.all(lo == -1.0) and np.all(hi == 1.0))
        self._action_identity = unit or not bool(np.all(np.abs(hi - lo) < 1e6))
        self._action_lo, self._action_hi = lo, hi

        size = self.image_size
        offw, offh = self.physics.model.vis.global_.offwidth, self.physics.model.vis.global_.offheight
        if size > min(offw, offh):
            raise ValueError(f"image_size {size} exceeds the model's offscreen buffer {offw}x{offh}")
        try:
            # One persistent camera (dm_control's physics.render makes a new scene every call).
            self._camera = engine.Camera(self.physics, height=size, width=size, camera_id=self.camera_id)
        except Exception as exc:  # a GL failure: say what to install
            raise SetupError(
                f"could not create a MuJoCo rendering context ({type(exc).__name__}: {exc}). Install EGL "
                f"({DEBIAN_PACKAGES['egl']}) or OSMesa ({DEBIAN_PACKAGES['osmesa']}) and/or set MUJOCO_GL"
            ) from exc
        if self.cfg.render_quality == "draft":  # the passes that cost ~90% of a llvmpipe colour render
            flags = self._camera.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._compositor: Compositor | None = None
        self._skybox: SkyboxBackground | None = None
        if self._videos and self.compositing == "paste":
            self._compositor = Compositor(self.physics.model, self.ground_alpha)
        elif self._videos:  # before the colour distraction saves the colours it perturbs
            self._skybox = SkyboxBackground(self.physics, self.ground_alpha, self.cfg.resolved_skybox_size)
        self._color = ColorDistraction(self.physics.model, self.cfg.color_distraction)
        self._camera_distraction = CameraDistraction(
            self.physics, self.camera_id, self.cfg.camera_distraction
        )
        self._backup_data = mujoco.MjData(self.physics.model.ptr)

    # ----------------------------------------------------------------------------------------
    # Seeding
    # ----------------------------------------------------------------------------------------

    @staticmethod
    def _split_seed(seed: int) -> tuple[int, np.random.SeedSequence, np.random.SeedSequence]:
        ss = np.random.SeedSequence(int(seed) & 0xFFFFFFFFFFFFFFFF)
        physics, bg, distract = ss.spawn(3)
        return int(physics.generate_state(1)[0]), bg, distract

    def _init_streams(self) -> None:
        self._bg_rng = np.random.default_rng(self._bg_seed)
        self._distract_rng = np.random.default_rng(self._distract_seed)
        n = len(self._videos)
        # A video drawn per episode (random, either split), or in turn: the training videos in
        # their order (alternate), the evaluation videos in a seeded permutation, so that k
        # evaluation episodes show k different videos (permutation).
        choice = self.cfg.train_video_choice if self.split == "train" else self.cfg.eval_video_choice
        self._random_videos = choice == "random"
        rotate = self.split == "unseen" and n and not self._random_videos
        self._order = self._bg_rng.permutation(n) if rotate else np.arange(n)
        self._episode = -1
        self._video_index = -1
        self._video_frame, self._video_direction = 0, 1
        self._physics_steps = 0
        self._needs_reset = True
        self._last_info: dict[str, Any] = {}

    def reseed(self, seed: int) -> None:
        """Restart all random streams from ``seed`` (as if constructed with it); the next
        :meth:`reset` begins episode 0. Used by the gymnasium adapter's ``reset(seed=...)``."""
        self.seed = int(seed)
        physics_seed, self._bg_seed, self._distract_seed = self._split_seed(self.seed)
        self.physics_seed = physics_seed
        self._env.task.random.seed(physics_seed)
        self._init_streams()

    def rng_state(self) -> dict[str, Any]:
        """The env's random streams and episode counter, JSON-ready: a checkpoint taken between
        episodes and restored with :meth:`set_rng_state` makes the following episodes the ones
        the original env would have played (same initial states, videos, start frames)."""
        kind, keys, pos, has_gauss, gauss = self._env.task.random.get_state()
        return {
            "task": [kind, keys.tolist(), int(pos), int(has_gauss), float(gauss)],
            "background": self._bg_rng.bit_generator.state,
            "distraction": self._distract_rng.bit_generator.state,
            "episode": self._episode,
        }

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`rng_state` (the next :meth:`reset` starts the next episode)."""
        kind, keys, pos, has_gauss, gauss = state["task"]
        self._env.task.random.set_state((kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, gauss))
        self._bg_rng.bit_generator.state = state["background"]
        self._distract_rng.bit_generator.state = state["distraction"]
        self._episode = int(state["episode"])
        self._needs_reset = True

    # ----------------------------------------------------------------------------------------
    # Simulator (sarl.envs.wrappers)
    # ----------------------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        """Start a new episode: pick its background video and start frame, draw distractions.

        Returns:
            ``(S, S, 3)`` uint8, the first frame.
        """
        self._check_open()
        self._episode += 1
        n = len(self._videos)
        if n:
            if self._random_videos:  # with replacement, as the Distracting Control Suite
                self._video_index = int(self._bg_rng.integers(n))
            else:  # in turn: episode i -> the i % n-th of the order
                self._video_index = int(self._order[self._episode % n])
            self._video_frame = int(self._bg_rng.integers(self._videos[self._video_index].num_frames))
            random_dir = self.cfg.video_direction == "random"
            self._video_direction = int(self._bg_rng.choice([-1, 1])) if random_dir else 1
        self._color.apply(self._distract_rng)
        self._env.reset()
        self._camera_distraction.apply(self._distract_rng)  # about the episode's initial state
        self._physics_steps = 0
        self._needs_reset = False
        frame = self.render()
        self._last_info = self._info()
        return frame

    def begin_step(self, action: np.ndarray) -> np.ndarray:
        """Check ``action`` (``(action_dim,)`` float in [-1, 1], clipped to it) and map it to the
        task's bounds; returns the float64 command of this agent step's physics steps."""
        self._check_open()
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.action_dim,):
            raise ValueError(f"action must have shape ({self.action_dim},), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        a = np.clip(a, -1.0, 1.0)
        if not self._action_identity:
            a = self._action_lo + (a + 1.0) * 0.5 * (self._action_hi - self._action_lo)
        return a

    def sim_step(self, command: np.ndarray) -> SimStep:
        """One dm_control step, no rendering. ``truncated`` at 1000 physics steps, ``terminated``
        only where the task itself ends the episode (no suite task of the paper does)."""
        ts = self._env.step(command)
        self._physics_steps += 1
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = not terminated and (ts.last() or self._physics_steps >= EPISODE_PHYSICS_STEPS)
        if terminated or truncated:
            self._needs_reset = True
        return SimStep(float(ts.reward or 0.0), terminated, truncated)

    def end_step(self) -> tuple[np.ndarray, dict[str, Any]]:
        """After the physics steps: the background video advances ``video_frames_per_step`` frames
        (unless static), then the one render. Returns ``(frame, info)``."""
        if self.cfg.resolved_dynamic and self._video_index >= 0:  # static backgrounds keep the start frame
            n = self._videos[self._video_index].num_frames
            self._video_frame, self._video_direction = advance(
                self._video_frame, self._video_direction, self.video_frames_per_step, n
            )
        frame = self.render()
        self._last_info = self._info()
        return frame, dict(self._last_info)

    def render(self) -> np.ndarray:
        """The current physics state over the current background frame, ``(S, S, 3)`` uint8."""
        return self._render_frame()

    def close(self) -> None:
        """Free the rendering scene and the physics' GL contexts (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._color.restore()
        self._camera_distraction.restore()
        try:
            self._camera.scene.free()
        except Exception:  # freeing twice or during interpreter exit is harmless
            pass
        try:
            self.physics.free()
        except Exception:
            pass

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    # ----------------------------------------------------------------------------------------
    # Rendering
    # ----------------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("environment is closed")

    def _info(self) -> dict[str, Any]:
        if self._video_index < 0:
            return {"background": "none", "video_frame": -1}
        video = self._videos[self._video_index]
        return {
            "background": video.name,
            "video_frame": self._video_frame,
            "video_direction": self._video_direction,
        }

    def _render_frame(self, video_index: int | None = None, video_frame: int | None = None) -> np.ndarray:
        """Render the current physics state over a background: ``(S, S, 3)`` uint8."""
        self.render_count += 1
        vi = self._video_index if video_index is None else video_index
        fi = self._video_frame if video_frame is None else video_frame
        if self._skybox is not None:  # the frame goes into the sky; MuJoCo renders the rest
            if vi >= 0:
                self._skybox.show(self._videos[vi].frames[fi], (vi, fi))
            else:
                self._skybox.show_original()
            return np.array(self._camera.render(), copy=True)
        # Camera.render returns a view of its reusable buffer: copy before the second pass.
        rgb = np.array(self._camera.render(), copy=True)
        if vi >= 0 and self._compositor is not None:
            bg = self._videos[vi].frames[fi]
            seg = self._camera.render(segmentation=True)
            rgb = self._compositor.composite(rgb, seg, bg)
        return rgb

    # ----------------------------------------------------------------------------------------
    # Analysis hooks (t-SNE / invariance analysis: sarl.envs.capabilities)
    # ----------------------------------------------------------------------------------------

    @property
    def num_videos(self) -> int:
        """Number of background videos of this env's split (0 for ``backgrounds='none'``)."""
        return len(self._videos)

    @property
    def video_names(self) -> list[str]:
        """Names of this split's background videos, by index."""
        return [v.name for v in self._videos]

    @property
    def last_info(self) -> dict[str, Any]:
        """The info of the last reset/step (background name, video frame)."""
        return dict(self._last_info)

    def physics_state(self) -> np.ndarray:
        """A copy of ``physics.get_state()`` (qpos, qvel, act): ``(n,)`` float64."""
        return np.array(self.physics.get_state(), copy=True)

    def true_state(self) -> np.ndarray:
        """The task's state observation, flattened (dm_control's ``task.get_observation``, the
        observation state-based agents learn from), float64: the target of the linear probe.

        Not ``concat(qpos, qvel)``: a hinge's angle in qpos keeps winding (a cartpole pole spun
        seven times reads 43 rad, the image of 43 - 14 pi), and a tracking camera never shows
        a walker's x position, so no encoder could predict them from pixels. The task's
        observation gives angles as cos and sin and leaves such positions out (cartpole: cart
        position, cos and sin of the pole angle, both velocities)."""
        obs = self._env.task.get_observation(self.physics)
        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in obs.values()])

    def background_masks(self, states: list[np.ndarray]) -> np.ndarray:
        """Where a background can show in each state's image: ``(len(states), S, S)`` bool, True
        on pixels that a segmentation render of the state calls sky (nothing drawn, which with
        the skybox includes a floor of alpha 0) or a plane geom (floors, reacher's walls). Every
        other pixel shows the agent, whatever the video (but for its one-pixel antialiased edge).
        The env's own simulation state is restored bit-exactly afterwards."""
        self._check_open()
        mj = self._mujoco
        model, data = self.physics.model.ptr, self.physics.data.ptr
        planes = np.flatnonzero(np.asarray(self.physics.model.geom_type) == mj.mjtGeom.mjGEOM_PLANE)
        mj.mj_copyData(self._backup_data, model, data)
        masks = []
        try:
            for s in states:
                self.physics.set_state(np.asarray(s, dtype=np.float64))
                self.physics.forward()
                seg = np.array(self._camera.render(segmentation=True), copy=True)
                plane = (seg[..., 1] == mj.mjtObj.mjOBJ_GEOM) & np.isin(seg[..., 0], planes)
                masks.append((seg[..., 0] == -1) | plane)
        finally:
            mj.mj_copyData(data, model, self._backup_data)
        return np.stack(masks) if masks else np.zeros((0, self.image_size, self.image_size), bool)

    def render_stack(
        self, states: list[np.ndarray], video: int, start_frame: int, direction: int = 1
    ) -> np.ndarray:
        """Render physics states over background ``video`` as one stacked observation.

        Frame ``k`` shows ``states[k]`` over the video frame an episode would show ``k`` agent
        steps after ``start_frame`` playing in ``direction`` (``k * video_frames_per_step``
        playback steps, bouncing at the ends; ``start_frame`` throughout when
        ``cfg.resolved_dynamic`` is False), exactly as an episode would have shown them. The env's
        own simulation state is restored bit-exactly afterwards, so a running episode continues
        as if nothing happened.

        Args:
            states: ``frame_stack`` arrays as returned by :meth:`physics_state`.
            video: index into :attr:`video_names` (use -1 for no background).
            start_frame: video frame of the first state (``info["video_frame"]``); a value past
                the video's end is the frame reached by playing that many steps forward from 0.
            direction: playback direction at ``start_frame`` (``info["video_direction"]``).

        Returns:
            ``(3 * frame_stack, S, S)`` uint8.
        """
        self._check_open()
        if len(states) != self.frame_stack:
            raise ValueError(f"render_stack needs {self.frame_stack} states (frame_stack), got {len(states)}")
        if not (video == -1 or 0 <= video < len(self._videos)):
            raise ValueError(
                f"video index {video} out of range: this split has {len(self._videos)} videos "
                f"{self.video_names} (-1 = no background)"
            )
        size = self.physics.get_state().shape
        for s in states:
            if np.shape(s) != size:
                raise ValueError(f"each state must have shape {size} (physics_state()), got {np.shape(s)}")
        if start_frame < 0:
            raise ValueError(f"start_frame must be >= 0, got {start_frame}")
        playback = [0] * len(states)
        if video >= 0:
            n = self._videos[video].num_frames
            start = int(start_frame)
            frame, d = advance(0, 1, start, n) if start >= n else (start, direction)
            step = self.video_frames_per_step if self.cfg.resolved_dynamic else 0
            for k in range(len(states)):
                playback[k] = frame
                frame, d = advance(frame, d, step, n)
        mj = self._mujoco
        model, data = self.physics.model.ptr, self.physics.data.ptr
        mj.mj_copyData(self._backup_data, model, data)
        count = self.render_count
        try:
            frames = []
            for s, frame in zip(states, playback, strict=True):
                self.physics.set_state(np.asarray(s, dtype=np.float64))
                self.physics.forward()
                rgb = self._render_frame(video_index=video, video_frame=frame)
                frames.append(np.ascontiguousarray(rgb.transpose(2, 0, 1)))
        finally:
            mj.mj_copyData(data, model, self._backup_data)
            self.render_count = count  # analysis renders are not agent-step renders
        return np.concatenate(frames, axis=0)
