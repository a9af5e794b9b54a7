"""Distractions: background compositing by segmentation, colour and camera perturbations.

Background (the paper's distraction). MuJoCo renders the scene twice per agent step from the same
``mjvScene``-state: once in colour and once as a segmentation image whose pixels carry the
(object id, object type) that covers them. Skybox pixels (nothing drawn: id -1) take the video
frame; pixels of plane geoms (``mjGEOM_PLANE``: the floor, and e.g. reacher's arena walls) are
blended ``alpha * floor + (1 - alpha) * video``; all other pixels — the agent — are left exactly as
rendered. This is what the Distracting Control Suite does with a skybox texture and a
semi-transparent floor material, but without re-uploading a texture every step: the segmentation
pass costs a few ms (no shadows, reflections or multisampling) against 15-50 ms for the colour
pass, and the composite ~0.1 ms.

Colour and camera distractions (the Distracting Control Suite's other two kinds) perturb model
fields once per episode and restore the original values before the next perturbation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# MuJoCo enum values (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtObj.mjOBJ_GEOM); imported lazily
# elsewhere because importing mujoco's rendering must wait for the GL backend choice.
_GEOM_PLANE = 0
_OBJ_GEOM = 5


def plane_geom_ids(model: Any) -> np.ndarray:
    """Ids of the model's plane geoms (floors, walls): ``(k,)`` int.

    Args:
        model: a ``mujoco.MjModel`` or dm_control ``MjModel`` wrapper (needs ``geom_type``).
    """
    return np.flatnonzero(np.asarray(model.geom_type) == _GEOM_PLANE)


class Compositor:
    """Composite a background frame behind a rendered scene using its segmentation.

    Args:
        model: the MuJoCo model (its plane geoms are found once, here).
        ground_alpha: opacity of plane geoms over the background, in [0, 1].
    """

    def __init__(self, model: Any, ground_alpha: float) -> None:
        if not 0.0 <= ground_alpha <= 1.0:
            raise ValueError(f"ground_alpha must be in [0, 1], got {ground_alpha}")
        self.ground_alpha = float(ground_alpha)
        ngeom = int(model.ngeom)
        # Lookup by geom id + 1 (so id -1, the skybox, indexes entry 0): weight of the render.
        self._weight_lut = np.ones(ngeom + 1, dtype=np.float32)
        self._weight_lut[0] = 0.0
        self._weight_lut[plane_geom_ids(model) + 1] = self.ground_alpha
        self.plane_ids = plane_geom_ids(model)

    def weights(self, seg: np.ndarray) -> np.ndarray:
        """Per-pixel weight of the rendered colour: 0 sky, ``alpha`` planes, 1 agent.

        Args:
            seg: ``(H, W, 2)`` int32 segmentation (object id, object type) from
                ``physics.render(segmentation=True)``; sky is (-1, -1).

        Returns:
            ``(H, W)`` float32.
        """
        ids, types = seg[..., 0], seg[..., 1]
        # Only geoms are looked up by id; other object types (tendons, skins, flexes) are agent.
        geom_ids = np.where((types == _OBJ_GEOM) | (ids < 0), ids, -2)
        w = self._weight_lut[np.clip(geom_ids + 1, 0, None)]
        return np.where(geom_ids == -2, np.float32(1.0), w)

    def background_mask(self, seg: np.ndarray) -> np.ndarray:
        """``(H, W)`` bool: pixels where the background shows (sky, and planes when alpha < 1)."""
        return self.weights(seg) < 1.0

    def composite(self, rgb: np.ndarray, seg: np.ndarray, background: np.ndarray) -> np.ndarray:
        """Blend ``background`` behind ``rgb``.

        Args:
            rgb: ``(H, W, 3)`` uint8 render.
            seg: ``(H, W, 2)`` int32 segmentation of the same view.
            background: ``(H, W, 3)`` uint8 video frame.

        Returns:
            ``(H, W, 3)`` uint8; agent pixels are bitwise equal to ``rgb``.
        """
        w = self.weights(seg)
        if self.ground_alpha in (0.0, 1.0):
            # Only 0/1 weights: a select, exact and cheaper than blending.
            return np.where((w > 0.5)[..., None], rgb, background)
        w3 = w[..., None]
        out = background.astype(np.float32)
        out += w3 * (rgb.astype(np.float32) - out)
        out = np.rint(out).astype(np.uint8)
        # Keep the agent's pixels bit-exact (no float round trip).
        return np.where((w == 1.0)[..., None], rgb, out)


# ============================================================================================
# Colour and camera distractions
# ============================================================================================


class ColorDistraction:
    """Per-episode random colours of the agent (Distracting Control Suite's colour distraction).

    Each episode, every RGB channel of every material used by a visible non-plane geom (and of
    the rgba of such geoms without a material) is shifted by ``U(-scale, scale)`` and clipped to
    [0, 1]. ``scale`` 1 allows any colour.

    Args:
        model: dm_control ``MjModel`` wrapper or ``mujoco.MjModel`` (fields are edited in place).
        scale: in [0, 1]; 0 disables the distraction.
    """

    def __init__(self, model: Any, scale: float) -> None:
        if not 0.0 <= scale <= 1.0:
            raise ValueError(f"color_distraction must be in [0, 1], got {scale}")
        self.scale = float(scale)
        self._model = model
        geom_type = np.asarray(model.geom_type)
        # Groups 0-2 are what dm_control renders by default; higher groups are invisible helpers.
        agent = (geom_type != _GEOM_PLANE) & (np.asarray(model.geom_group) <= 2)
        matid = np.asarray(model.geom_matid)
        self._mat_ids = np.unique(matid[agent & (matid >= 0)])
        self._geom_ids = np.flatnonzero(agent & (matid < 0))
        self._mat_rgba0 = np.array(model.mat_rgba[self._mat_ids], copy=True)
        self._geom_rgba0 = np.array(model.geom_rgba[self._geom_ids], copy=True)

    def restore(self) -> None:
        """Put the original colours back."""
        self._model.mat_rgba[self._mat_ids] = self._mat_rgba0
        self._model.geom_rgba[self._geom_ids] = self._geom_rgba0

    def apply(self, rng: np.random.Generator) -> None:
        """Restore, then draw this episode's colours."""
        self.restore()
        if self.scale == 0.0:
            return
        for ids, base, field in (
            (self._mat_ids, self._mat_rgba0, "mat_rgba"),
            (self._geom_ids, self._geom_rgba0, "geom_rgba"),
        ):
            if len(ids) == 0:
                continue
            new = base.copy()
            new[:, :3] = np.clip(base[:, :3] + rng.uniform(-self.scale, self.scale, (len(ids), 3)), 0.0, 1.0)
            getattr(self._model, field)[ids] = new


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _mat_to_quat(m: np.ndarray) -> np.ndarray:
    # Shepperd's method: pick the largest diagonal term for numerical stability.
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat = np.asarray(q)
    return quat / np.linalg.norm(quat)


def _axis_rot(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    c, s, C = math.cos(angle), math.sin(angle), 1 - math.cos(angle)
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


class CameraDistraction:
    """Per-episode random camera pose (Distracting Control Suite's camera distraction).

    The camera orbits the point it looks at (at the distance of its original offset): yaw about
    the vertical up to ``scale * 30`` degrees, pitch about its right axis up to ``scale * 20``,
    roll about its view axis up to ``scale * 15``, and its distance scales by up to
    ``1 +- 0.25 * scale``. Fixed cameras are edited through ``cam_pos``/``cam_quat``; tracking
    cameras (``trackcom``/``track``, e.g. cheetah, walker) through ``cam_pos0``/``cam_mat0``,
    which MuJoCo uses for them.

    Args:
        model: dm_control ``MjModel`` wrapper or ``mujoco.MjModel``.
        camera_id: the rendered camera.
        scale: in [0, 1]; 0 disables the distraction.
    """

    MAX_YAW = math.radians(30)
    MAX_PITCH = math.radians(20)
    MAX_ROLL = math.radians(15)
    MAX_ZOOM = 0.25

    def __init__(self, model: Any, camera_id: int, scale: float) -> None:
        if not 0.0 <= scale <= 1.0:
            raise ValueError(f"camera_distraction must be in [0, 1], got {scale}")
        self.scale = float(scale)
        self._model = model
        self._cam = int(camera_id)
        self._mode = int(model.cam_mode[self._cam])
        self._saved = {
            f: np.array(getattr(model, f)[self._cam], copy=True)
            for f in ("cam_pos", "cam_quat", "cam_pos0", "cam_mat0")
        }

    def restore(self) -> None:
        """Put the original camera pose back."""
        for f, v in self._saved.items():
            getattr(self._model, f)[self._cam] = v

    def apply(self, rng: np.random.Generator) -> None:
        """Restore, then draw this episode's camera pose."""
        self.restore()
        if self.scale == 0.0:
            return
        yaw = rng.uniform(-1, 1) * self.scale * self.MAX_YAW
        pitch = rng.uniform(-1, 1) * self.scale * self.MAX_PITCH
        roll = rng.uniform(-1, 1) * self.scale * self.MAX_ROLL
        zoom = 1.0 + rng.uniform(-1, 1) * self.scale * self.MAX_ZOOM
        tracking = self._mode in (1, 2)  # mjCAMLIGHT_TRACK, mjCAMLIGHT_TRACKCOM
        if tracking:
            pos = self._saved["cam_pos0"].astype(np.float64)
            rot = self._saved["cam_mat0"].reshape(3, 3).astype(np.float64)
        else:
            pos = self._saved["cam_pos"].astype(np.float64)
            rot = _quat_to_mat(self._saved["cam_quat"].astype(np.float64))
        # MuJoCo cameras look along their -z axis; x is right.
        forward, right = -rot[:, 2], rot[:, 0]
        dist = max(float(np.linalg.norm(pos)), 1e-3)
        pivot = pos + forward * dist

        def turned(pitch: float) -> tuple[np.ndarray, np.ndarray]:
            turn = (
                _axis_rot(np.array([0.0, 0.0, 1.0]), yaw) @ _axis_rot(right, pitch) @ _axis_rot(forward, roll)
            )
            return turn, pivot + turn @ (pos - pivot) * zoom

        turn, new_pos = turned(pitch)
        if pos[2] > 0 and new_pos[2] < 0.5 * pos[2]:
            # Pitching down this far would take a low camera (cartpole's) under the floor:
            # pitch the other way instead.
            turn, new_pos = turned(-pitch)
        new_rot = turn @ rot
        if tracking:
            self._model.cam_pos0[self._cam] = new_pos
            self._model.cam_mat0[self._cam] = new_rot.reshape(-1)
        else:
            self._model.cam_pos[self._cam] = new_pos
            self._model.cam_quat[self._cam] = _mat_to_quat(new_rot)
