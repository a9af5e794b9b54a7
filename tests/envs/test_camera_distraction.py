"""The camera distraction places the camera as the Distracting Control Suite's ``camera.py``
does (static case): known answers for fixed, top-down and tracking cameras, computed by hand
from the rule in docs/envs.md, for scripted draws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dm_control import suite

from sarl.envs.distract import CameraDistraction


class Draws:
    """A stand-in for the distraction's random stream: ``uniform(lo, hi)`` returns the next
    fraction of the way from ``lo`` to ``hi``, so the test knows every value drawn."""

    def __init__(self, *fractions: float) -> None:
        self.fractions = list(fractions)

    def uniform(self, lo: float, hi: float) -> float:
        return lo + self.fractions.pop(0) * (hi - lo)


def _physics(domain: str, task: str):
    physics = suite.load(domain, task, task_kwargs={"random": 0}).physics
    physics.forward()
    return physics


def _pose(physics, cam: int) -> tuple[np.ndarray, np.ndarray]:
    return np.array(physics.data.cam_xpos[cam]), np.array(physics.data.cam_xmat[cam]).reshape(3, 3)


def _assert_looks_at(mat: np.ndarray, pos: np.ndarray, target: np.ndarray) -> None:
    forward = -mat[:, 2]  # MuJoCo cameras look along -z
    want = (target - pos) / np.linalg.norm(target - pos)
    np.testing.assert_allclose(forward, want, atol=1e-12)
    np.testing.assert_allclose(mat.T @ mat, np.eye(3), atol=1e-12)


def test_a_fixed_camera_moves_on_the_sphere_about_the_origin_and_keeps_looking_at_its_point():
    """cartpole's fixed camera at (0, -4, 1): azimuth -pi/2, polar atan2(4, 1), distance
    sqrt(17). Scale 0.3, draws at the top of each range (azimuth -pi/2 + 0.15 pi; polar clipped
    to pi/2, the horizon; distance 1.45 x) and the middle of the roll's (0)."""
    physics = _physics("cartpole", "swingup")
    cam_pos0, cam_mat0 = _pose(physics, 0)
    reach = np.linalg.norm(cam_pos0 - physics.data.subtree_com[1])
    target = cam_pos0 + cam_mat0 @ np.array([0.0, 0.0, -reach])
    CameraDistraction(physics, 0, 0.3).apply(Draws(1.0, 1.0, 1.0, 0.5))
    pos, mat = _pose(physics, 0)
    azimuth, r = -math.pi / 2 + 0.15 * math.pi, math.sqrt(17) * 1.45
    np.testing.assert_allclose(pos, [r * math.cos(azimuth), r * math.sin(azimuth), 0.0], atol=1e-12)
    _assert_looks_at(mat, pos, target)
    assert abs(mat[2, 0]) < 1e-12  # no roll: the right axis is level


def test_the_roll_turns_the_camera_about_its_view_axis():
    physics = _physics("cartpole", "swingup")
    distraction = CameraDistraction(physics, 0, 0.3)
    distraction.apply(Draws(0.3, 0.6, 0.2, 0.5))
    level = _pose(physics, 0)[1]
    distraction.apply(Draws(0.3, 0.6, 0.2, 1.0))  # roll at the top of its range: 0.15 pi
    rolled = _pose(physics, 0)[1]
    np.testing.assert_allclose(rolled[:, 2], level[:, 2], atol=1e-12)  # same view axis
    right, rolled_right = level[:, 0], rolled[:, 0]
    angle = math.atan2(np.dot(np.cross(right, rolled_right), level[:, 2]), np.dot(right, rolled_right))
    assert angle == pytest.approx(0.15 * math.pi, abs=1e-12)


def test_a_camera_straight_above_tilts_any_way_and_a_negative_polar_angle_turns_half_round():
    """reacher's camera, straight above the origin at 0.75: no upper-half limit. Scale 0.2
    (delta 0.1 pi), azimuth drawn at -delta / 2 and polar at -delta: the point is re-expressed
    with polar +delta at azimuth pi - delta / 2, which the azimuth's range [-delta, delta] clips
    to delta; distance 1.1 x."""
    physics = _physics("reacher", "easy")
    cam_pos0, _ = _pose(physics, 0)
    reach = np.linalg.norm(cam_pos0 - physics.data.subtree_com[1])
    CameraDistraction(physics, 0, 0.2).apply(Draws(0.25, 0.0, 0.5, 0.5))
    pos, mat = _pose(physics, 0)
    d, r = 0.1 * math.pi, 0.75 * 1.1
    want = r * np.array([math.sin(d) * math.cos(d), math.sin(d) * math.sin(d), math.cos(d)])
    np.testing.assert_allclose(pos, want, atol=1e-12)
    _assert_looks_at(mat, pos, np.array([0.0, 0.0, 0.75 - reach]))
    # turned the least from looking straight down: the turn's axis is horizontal
    axis = np.array([mat[2, 1] - mat[1, 2], mat[0, 2] - mat[2, 0], mat[1, 0] - mat[0, 1]])
    assert abs(axis[2]) < 1e-12 and np.linalg.norm(axis) > 0.1


def test_a_trackcom_camera_is_placed_about_the_com_and_follows_it():
    """cheetah's trackcom camera: the rendered pose (cam_xpos, what MuJoCo computes from
    cam_poscom0) moves, and stays at the same offset from the com as the cheetah moves."""
    physics = _physics("cheetah", "run")
    com = np.array(physics.data.subtree_com[1])
    start = _pose(physics, 0)[0] - com
    CameraDistraction(physics, 0, 0.3).apply(Draws(0.5, 0.5, 1.0, 0.5))
    offset = _pose(physics, 0)[0] - np.array(physics.data.subtree_com[1])
    np.testing.assert_allclose(np.linalg.norm(offset), 1.45 * np.linalg.norm(start), rtol=1e-12)
    physics.data.ctrl[:] = 0.5
    for _ in range(100):
        physics.step()
    assert np.linalg.norm(physics.data.subtree_com[1] - com) > 0.01  # the cheetah moved
    np.testing.assert_allclose(_pose(physics, 0)[0] - physics.data.subtree_com[1], offset, atol=1e-12)


def test_a_camera_starting_at_plus_y_keeps_to_its_own_side():
    """quadruped's camera 2 (trackcom, at +y of the com): the ranges are taken in the frame
    turned to put it at -y, so at every extreme of the azimuth it stays at +y."""
    physics = _physics("quadruped", "walk")
    for azimuth in (0.0, 1.0):
        CameraDistraction(physics, 2, 1.0).apply(Draws(azimuth, 1.0, 0.5, 0.5))
        offset = _pose(physics, 2)[0] - physics.data.subtree_com[1]
        assert offset[1] >= -1e-9 and offset[2] >= -1e-9, offset


def test_restore_and_scale_zero_put_the_original_pose_back():
    physics = _physics("walker", "walk")
    original = _pose(physics, 0)
    distraction = CameraDistraction(physics, 0, 0.5)
    distraction.apply(Draws(0.9, 0.1, 0.8, 0.7))
    assert np.abs(_pose(physics, 0)[0] - original[0]).max() > 0.1
    distraction.restore()
    physics.forward()
    for got, want in zip(_pose(physics, 0), original, strict=True):
        np.testing.assert_array_equal(got, want)
    CameraDistraction(physics, 0, 0.0).apply(Draws())  # draws nothing
    np.testing.assert_array_equal(_pose(physics, 0)[0], original[0])


def test_a_targetbody_camera_is_refused_with_what_to_do():
    physics = _physics("cartpole", "swingup")
    physics.model.cam_mode[0] = 3  # mjCAMLIGHT_TARGETBODY
    with pytest.raises(ValueError, match="needs a fixed, track or trackcom camera.*set camera_distraction=0"):
        CameraDistraction(physics, 0, 0.1)
    CameraDistraction(physics, 0, 0.0)  # off: any camera
