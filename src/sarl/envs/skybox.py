"""The video in the skybox: the Distracting Control Suite's background, rendered by MuJoCo.

The Suite does not paste its video over the image. It writes each video frame into the model's
skybox texture, makes the floor's ``grid`` material semi-transparent (``ground_alpha``: 0.3, 0.0
on reacher, 1.0 on walker and cheetah) and uploads the texture to the renderer whenever the frame
changes. MuJoCo then renders the scene, so the camera sees the frame in perspective: on cartpole
about u 0.30-0.71, v 0.30-0.56 of it, mirrored left-right (docs/envs.md measures every paper
task), behind a faint floor grid; reacher's walls, another material, stay opaque.

:class:`SkyboxBackground` does the same on today's MuJoCo:

* the skybox texture is made one square face of ``size`` texels, which MuJoCo repeats on all six
  sides of the cube, as the Suite does with its 800-texel face (the model's ``tex_height`` is six
  faces high; the Suite sets it to one);
* a frame is written into that face row for row, as the Suite writes it (no flip), and uploaded
  (``mjr_uploadTexture``, with the physics' GL context current) only when it differs from the one
  uploaded last, right before a render: the video advances at every physics step, but only the
  frame of the render at the end of an agent step is ever uploaded;
* nothing is pasted: every pixel is MuJoCo's.

The frames come at ``size x size`` from the video sources (:mod:`sarl.envs.backgrounds`), fitted
the Suite's way (``stretch``: the whole frame, by the Suite's bilinear resize,
:func:`sarl.envs.video.resize_bilinear`). At the Suite's 800-texel face the 84-px renders equal
the Suite's bit for bit (tests/envs/test_skybox.py); an upload costs ~26 ms there. 200 texels cost
~4 ms and give renders 1.7-2.0/255 per pixel from the Suite's on average (docs/envs.md;
:func:`sarl.config.skybox_size_for`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

# mujoco.mjtTexture.mjTEXTURE_SKYBOX; the enum is read lazily elsewhere (the GL backend choice
# must come before mujoco's rendering modules are imported), so it is spelled out here.
_TEXTURE_SKYBOX = 2

#: The material that the Suite makes see-through (dm_control's floors all use it).
GROUND_MATERIAL = "grid"


def skybox_texture_id(model: Any) -> int:
    """Id of the model's skybox texture; ``ValueError`` if it has none.

    Args:
        model: a ``mujoco.MjModel`` or dm_control ``MjModel`` wrapper.
    """
    ids = np.flatnonzero(np.asarray(model.tex_type) == _TEXTURE_SKYBOX)
    if len(ids) == 0:
        raise ValueError(
            "compositing='skybox' needs a model with a skybox texture (dm_control's suite models "
            "all have one); this model has none: use env.compositing=paste"
        )
    return int(ids[0])


class SkyboxBackground:
    """Shows background frames in a physics' skybox texture, and the floor at ``ground_alpha``.

    Args:
        physics: a dm_control ``Physics`` (its model is edited in place; its GL context uploads).
        ground_alpha: opacity of the ``grid`` material (the floors), in [0, 1].
        size: side of the texture face, in texels: at most what the model's texture holds
            (800 x 4800 in dm_control's models).

    Attributes:
        texture_id: the skybox texture.
        size: the face size.
        uploads: textures uploaded so far (one per change of the frame shown).
    """

    def __init__(self, physics: Any, ground_alpha: float, size: int) -> None:
        if not 0.0 <= ground_alpha <= 1.0:
            raise ValueError(f"ground_alpha must be in [0, 1], got {ground_alpha}")
        model = physics.model
        self._physics = physics
        self.texture_id = tid = skybox_texture_id(model)
        self.size = int(size)
        self._channels = int(model.tex_nchannel[tid])
        self._adr = int(model.tex_adr[tid])
        capacity = int(model.tex_width[tid]) * int(model.tex_height[tid])
        if self.size < 1 or self.size * self.size > capacity:
            raise ValueError(
                f"skybox_size {self.size} does not fit the model's skybox texture "
                f"({int(model.tex_width[tid])}x{int(model.tex_height[tid])} texels)"
            )
        self._original = (
            int(model.tex_width[tid]),
            int(model.tex_height[tid]),
            np.array(model.tex_data[self._adr : self._adr + capacity * self._channels], copy=True),
        )
        self.ground_alpha = float(ground_alpha)
        names = [model.id2name(i, "material") for i in range(int(model.nmat))]
        self._grid = names.index(GROUND_MATERIAL) if GROUND_MATERIAL in names else -1
        if self._grid >= 0:
            model.mat_rgba[self._grid, 3] = self.ground_alpha
        self._shown: Any = None  # key of the frame in the uploaded texture; None: the original
        self.uploads = 0

    @property
    def shown(self) -> Any:
        """Key of the frame the uploaded texture holds (None: the model's own sky)."""
        return self._shown

    def show(self, frame: np.ndarray, key: Any) -> bool:
        """Make the skybox show ``frame`` at the next render; uploads only when ``key`` differs
        from the key of the frame shown now.

        Args:
            frame: ``(size, size, 3)`` uint8; row 0 is written first, as the Suite writes it.
            key: identifies ``frame`` (e.g. ``(video, frame index)``); not None.

        Returns:
            Whether the texture was uploaded.
        """
        if key is not None and key == self._shown:
            return False
        if frame.shape != (self.size, self.size, 3) or frame.dtype != np.uint8:
            raise ValueError(
                f"skybox frame must be ({self.size}, {self.size}, 3) uint8, got {frame.shape} {frame.dtype}"
            )
        model, tid = self._physics.model, self.texture_id
        model.tex_width[tid] = model.tex_height[tid] = self.size
        n = self.size * self.size
        if self._channels == 3:
            model.tex_data[self._adr : self._adr + 3 * n] = frame.reshape(-1)
        else:  # RGBA textures: opaque
            texels = np.full((n, self._channels), 255, np.uint8)
            texels[:, :3] = frame.reshape(n, 3)
            model.tex_data[self._adr : self._adr + self._channels * n] = texels.reshape(-1)
        self._upload()
        self._shown = key
        return True

    def show_original(self) -> None:
        """Put the model's own sky back (uploaded if it is not shown now)."""
        if self._shown is None:
            return
        width, height, data = self._original
        model, tid = self._physics.model, self.texture_id
        model.tex_width[tid], model.tex_height[tid] = width, height
        model.tex_data[self._adr : self._adr + len(data)] = data
        self._upload()
        self._shown = None

    def _upload(self) -> None:
        import mujoco

        physics = self._physics
        with physics.contexts.gl.make_current() as ctx:
            ctx.call(
                mujoco.mjr_uploadTexture, physics.model.ptr, physics.contexts.mujoco.ptr, self.texture_id
            )
        self.uploads += 1
