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
_CAM_FIXED, _CAM_TRACK, _CAM_TRACKCOM = 0, 1, 2  # mujoco.mjtCamLight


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


def _axis_rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about ``axis`` (Rodrigues)."""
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


def to_sphere(v: np.ndarray) -> tuple[float, float, float]:
    """``(r, azimuth, polar)`` of a point: azimuth from +x towards +y, polar angle from +z."""
    x, y, z = (float(c) for c in v)
    return math.sqrt(x * x + y * y + z * z), math.atan2(y, x), math.atan2(math.hypot(x, y), z)


def from_sphere(r: float, azimuth: float, polar: float) -> np.ndarray:
    """The point at ``(r, azimuth, polar)`` (the inverse of :func:`to_sphere`)."""
    return r * np.array(
        [math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth), math.cos(polar)]
    )


def look_at_level(forward: np.ndarray) -> np.ndarray:
    """The camera frame (columns: right, up, backward; MuJoCo cameras look along -z) looking
    along ``forward`` with its right axis horizontal: turned about +z by the forward
    direction's azimuth, then tilted by its elevation. Straight up or down it is turned by 0."""
    f = forward / np.linalg.norm(forward)
    heading = math.atan2(f[0], f[1])  # clockwise from +y
    right = np.array([math.cos(heading), -math.sin(heading), 0.0])
    back = -f
    return np.stack([right, np.cross(back, right), back], axis=1)


def look_at_turned(forward: np.ndarray) -> np.ndarray:
    """The camera frame looking along ``forward`` that is the smallest rotation of the
    unrotated camera (looking along -z, right +x): for cameras that start looking straight down,
    where a level right axis would spin with the azimuth."""
    f = forward / np.linalg.norm(forward)
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(down, f)
    sin, cos = float(np.linalg.norm(axis)), float(np.dot(down, f))
    if sin < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    return _axis_rot(axis, math.atan2(sin, cos))


class CameraDistraction:
    """Per-episode random camera pose: the Distracting Control Suite's camera distraction, in
    its static form (one pose per episode), as its ``camera.py`` computes it.

    The camera's position is taken in spherical coordinates about a centre: the world origin for
    a fixed camera, the point it tracks for a ``track``/``trackcom`` camera. Each episode draws,
    uniformly and in this order, the azimuth and the polar angle within ``pi / 2 * scale`` of the
    original ones, the distance within ``[1 - 0.5 scale, 1 + 1.5 scale]`` times the original
    one, and a roll about the view axis within ``pi / 2 * scale``. The point drawn is expressed
    in spherical coordinates again and clipped to those ranges (a negative polar angle becomes a
    positive one half a turn round). The camera then looks at the point its original pose looked
    at, at the distance from it to the agent's root body (``subtree_com[1]``) when the episode
    starts, and the roll turns it about its view axis.

    A camera not straight above its centre stays in the upper half (polar angle in
    ``[0, pi / 2]``) and on the -y side of it (azimuth in ``[-pi, 0]``), the side DMC cameras
    look from, and keeps its right axis level. A camera starting elsewhere (quadruped's, at
    +y) is treated in the frame turned about z that puts it at -y. A camera straight above its
    centre (reacher's) may tilt any way, turned the least from looking down.

    Fixed cameras are edited through ``cam_pos``/``cam_quat`` (in their body's frame),
    tracking cameras through the fields MuJoCo places them by (``cam_mat0``, and ``cam_pos0``
    for ``track``, ``cam_poscom0`` for ``trackcom``); the pose is drawn once the episode's
    initial state exists (:meth:`apply` after the task's reset).

    Args:
        physics: dm_control ``Physics`` (its model's camera fields are edited in place).
        camera_id: the rendered camera: fixed, ``track`` or ``trackcom``.
        scale: in [0, 1]; 0 disables the distraction.
    """

    ZOOM_IN = 0.5
    ZOOM_OUT = 1.5

    def __init__(self, physics: Any, camera_id: int, scale: float) -> None:
        if not 0.0 <= scale <= 1.0:
            raise ValueError(f"camera_distraction must be in [0, 1], got {scale}")
        self.scale = float(scale)
        self._physics = physics
        model = physics.model
        self._cam = int(camera_id)
        self._mode = int(model.cam_mode[self._cam])
        if self.scale > 0 and self._mode not in (_CAM_FIXED, _CAM_TRACK, _CAM_TRACKCOM):
            raise ValueError(
                f"camera_distraction needs a fixed, track or trackcom camera; camera {self._cam} "
                f"has mode {self._mode} (targetbody or targetbodycom): set camera_distraction=0"
            )
        self._saved = {
            f: np.array(getattr(model, f)[self._cam], copy=True)
            for f in ("cam_pos", "cam_quat", "cam_pos0", "cam_poscom0", "cam_mat0")
        }

    def restore(self) -> None:
        """Put the original camera pose back (in the model; the data follows at the next
        forward pass)."""
        for f, v in self._saved.items():
            getattr(self._physics.model, f)[self._cam] = v

    def apply(self, rng: np.random.Generator) -> None:
        """Restore, then draw this episode's camera pose; the episode's initial state must be
        set (the task reset), and the rendered pose follows at once."""
        import mujoco

        physics, cam = self._physics, self._cam
        model, data = physics.model, physics.data
        self.restore()
        if self.scale == 0.0:
            return
        mujoco.mj_camlight(model.ptr, data.ptr)  # the original pose in this state
        body = int(model.cam_bodyid[cam])
        if self._mode == _CAM_FIXED:
            centre = np.zeros(3)
        elif self._mode == _CAM_TRACK:
            centre = np.array(data.xpos[body], dtype=np.float64)
        else:
            centre = np.array(data.subtree_com[body], dtype=np.float64)
        cam_pos = np.array(data.cam_xpos[cam], dtype=np.float64)
        cam_mat = np.array(data.cam_xmat[cam], dtype=np.float64).reshape(3, 3)
        reach = float(np.linalg.norm(cam_pos - data.subtree_com[1]))
        target = cam_pos + cam_mat @ np.array([0.0, 0.0, -reach]) - centre
        start = cam_pos - centre
        above = math.hypot(start[0], start[1]) < 1e-9
        # The frame the ranges are taken in: the world's, or turned so the camera starts at -y.
        turn = np.eye(3)
        if not above and start[1] >= 0:
            turn = _axis_rot(np.array([0.0, 0.0, 1.0]), -math.pi / 2 - to_sphere(start)[1])
        r0, azimuth0, polar0 = to_sphere(turn @ start)
        delta = math.pi / 2 * self.scale
        lo = np.array([r0 * max(1.0 - self.ZOOM_IN * self.scale, 0.0), azimuth0 - delta, polar0 - delta])
        hi = np.array([r0 * (1.0 + self.ZOOM_OUT * self.scale), azimuth0 + delta, polar0 + delta])
        if not above:
            lo[1:], hi[1:] = np.maximum(lo[1:], [-math.pi, 0.0]), np.minimum(hi[1:], [0.0, math.pi / 2])
        azimuth = rng.uniform(lo[1], hi[1])
        polar = rng.uniform(lo[2], hi[2])
        r = rng.uniform(lo[0], hi[0])
        roll = rng.uniform(-delta, delta)
        sphere = np.clip(to_sphere(from_sphere(r, azimuth, polar)), lo, hi)
        pos = turn.T @ from_sphere(*sphere)
        look = look_at_turned if above else look_at_level
        mat = look(target - pos) @ _axis_rot(np.array([0.0, 0.0, 1.0]), roll)
        pos = pos + centre
        if self._mode == _CAM_FIXED:  # in the frame of the camera's body (the world's, in DMC)
            body_pos = np.array(data.xpos[body], dtype=np.float64)
            body_mat = np.array(data.xmat[body], dtype=np.float64).reshape(3, 3)
            model.cam_pos[cam] = body_mat.T @ (pos - body_pos)
            mujoco.mju_mat2Quat(model.cam_quat[cam], (body_mat.T @ mat).reshape(-1))
        else:  # MuJoCo offsets a track camera by cam_pos0, a trackcom one by cam_poscom0
            getattr(model, "cam_pos0" if self._mode == _CAM_TRACK else "cam_poscom0")[cam] = pos - centre
            model.cam_mat0[cam] = mat.reshape(-1)
        mujoco.mj_camlight(model.ptr, data.ptr)
