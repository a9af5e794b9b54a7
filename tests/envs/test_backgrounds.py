"""Background video sources: built-in, DAVIS layout, folders; splits, framing, playback, errors,
compositing maths."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from sarl.envs import backgrounds as B
from sarl.envs import builtin_videos as builtin
from sarl.envs import video as V
from sarl.envs.distract import Compositor

SIZE = 32


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _write_jpgs(folder, n: int, seed: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        arr = rng.integers(0, 255, (24, 40, 3), dtype=np.uint8)  # landscape, like DAVIS 854x480
        Image.fromarray(arr).save(folder / f"{i:05d}.jpg", quality=90)


@pytest.fixture
def davis_root(tmp_path):
    """A tiny DAVIS-2017 layout: JPEGImages/480p/<video>/*.jpg for the train and eval names."""
    jpeg = tmp_path / "DAVIS" / "JPEGImages" / "480p"
    for i, name in enumerate(B.DAVIS_TRAIN_VIDEOS + B.DAVIS_EVAL_VIDEOS):
        _write_jpgs(jpeg / name, 3, seed=i)
    return tmp_path / "DAVIS"


class _Model:
    """The two fields Compositor reads, for a pure-numpy test of the blending maths."""

    def __init__(self, geom_type):
        self.geom_type = np.asarray(geom_type)
        self.ngeom = len(geom_type)


# --------------------------------------------------------------------------------------------
# splits
# --------------------------------------------------------------------------------------------


def test_builtin_train_and_eval_sets_are_disjoint():
    train = B.load_videos("builtin", "train", SIZE, num_train_videos=len(builtin.BUILTIN_TRAIN))
    unseen = B.load_videos("builtin", "unseen", SIZE)
    assert len(unseen) == 30 and len(B.load_videos("builtin", "train", SIZE)) == 2
    assert not {v.name for v in train} & {v.name for v in unseen}
    train_sources = {s for v in train for s in v.sources}
    eval_sources = {s for v in unseen for s in v.sources}
    assert train_sources and eval_sources
    assert not train_sources & eval_sources, train_sources & eval_sources
    # Every still named in a recipe exists on disk (shipped by an installed package).
    for s in train_sources | eval_sources:
        if s.startswith("still:"):
            assert builtin.still_path(s.split(":", 1)[1]).is_file()


def test_num_eval_videos_takes_the_first_evaluation_videos():
    every = [v.name for v in B.load_videos("builtin", "unseen", SIZE)]
    first = [v.name for v in B.load_videos("builtin", "unseen", SIZE, num_eval_videos=3)]
    assert len(every) == 30 and first == every[:3]
    # the training split is the training split's business
    assert len(B.load_videos("builtin", "train", SIZE, num_eval_videos=3)) == 2
    with pytest.raises(ValueError, match=r"num_eval_videos=31 but backgrounds='builtin' has 30 evaluation"):
        B.load_videos("builtin", "unseen", SIZE, num_eval_videos=31)


def test_davis_lists_are_disjoint_and_complete():
    assert len(B.DAVIS_EVAL_VIDEOS) == 30 == len(set(B.DAVIS_EVAL_VIDEOS))
    assert not set(B.DAVIS_TRAIN_VIDEOS) & set(B.DAVIS_EVAL_VIDEOS)


def test_builtin_videos_are_deterministic_and_distinct():
    spec_a, spec_b = builtin.BUILTIN_EVAL[0], builtin.BUILTIN_EVAL[-1]
    a1 = builtin.generate_builtin(spec_a, SIZE, 12)
    a2 = builtin.generate_builtin(spec_a, SIZE, 12)
    b = builtin.generate_builtin(spec_b, SIZE, 12)
    # Generated on a 16:9 canvas, like DAVIS' 854x480 frames.
    assert a1.shape == (12, SIZE, round(SIZE * 854 / 480), 3) and a1.dtype == np.uint8
    np.testing.assert_array_equal(a1, a2)
    assert np.abs(a1.astype(int) - b.astype(int)).mean() > 10
    # It moves: consecutive frames differ, and the video is not constant.
    assert all(np.any(a1[i] != a1[i + 1]) for i in range(11))
    assert a1.std() > 10


def test_playback_bounces_as_the_distracting_control_suite():
    # Its rule per step: i += d; i <= 0 -> (0, +1); i >= n -> (n - 1, -1).
    frames = [V.advance(0, 1, k, 4)[0] for k in range(12)]
    assert frames == [0, 1, 2, 3, 3, 2, 1, 0, 1, 2, 3, 3]
    backwards = [V.advance(2, -1, k, 4) for k in range(5)]
    assert backwards == [(2, -1), (1, -1), (0, 1), (1, 1), (2, 1)]
    assert V.advance(0, -1, 1, 4) == (0, 1)  # a start at 0 going back turns at once
    assert V.advance(0, 1, 7, 1) == (0, -1) and V.advance(0, 1, 8, 1)[0] == 0
    # Skipping whole periods (long jumps) gives the same as stepping one at a time.
    for n in (2, 3, 7):
        for start, d in ((0, -1), (n - 1, 1), (n // 2, -1)):
            state = (start, d)
            for k in range(1, 6 * n):
                state = V.advance(*state, 1, n)
                assert V.advance(start, d, k, n) == state, (n, start, d, k)
    with pytest.raises(ValueError, match="direction"):
        V.advance(0, 0, 1, 4)
    with pytest.raises(ValueError, match="out of range"):
        V.advance(4, 1, 1, 4)


def test_framing_stretches_or_crops_a_wide_frame():
    from PIL import Image

    wide = np.zeros((20, 40, 3), np.uint8)
    wide[:, :10] = 255  # the left quarter is white
    img = Image.fromarray(wide)
    stretched = V.fit_square(img, 8, "stretch")
    cropped = V.fit_square(img, 8, "crop")
    assert stretched.shape == cropped.shape == (8, 8, 3)
    assert stretched[:, 0].min() == 255 and stretched[:, -1].max() == 0  # whole frame kept
    assert cropped.max() == 0  # the centre square holds none of the white quarter
    with pytest.raises(ValueError, match="framing"):
        V.fit_square(img, 8, "letterbox")
    with pytest.raises(ValueError, match="framing"):
        B.load_videos("builtin", "train", SIZE, framing="zoom")
    # Built-in videos honour it too: the crop is the centre of the stretched canvas' source.
    spec = builtin.BUILTIN_TRAIN[0]
    canvas = builtin.generate_builtin(spec, SIZE, builtin.BUILTIN_NUM_FRAMES)
    crop = B.load_videos("builtin", "train", SIZE, framing="crop")[0].frames
    left = (canvas.shape[2] - SIZE) // 2
    np.testing.assert_array_equal(crop[5], canvas[5][:, left : left + SIZE])
    stretch = B.load_videos("builtin", "train", SIZE, framing="stretch")[0].frames
    assert stretch.shape == crop.shape and np.any(stretch[5] != crop[5])


#: OpenCV's ``cv2.resize(still, (w, h), interpolation=cv2.INTER_LINEAR)`` of real photographs
#: (scikit-image's and matplotlib's stills), sha256 of the output's bytes, first 16 hex digits:
#: the same from opencv-python-headless 4.10.0 and 5.1.0. Up, down, both at once, odd sizes,
#: and the exact 2:1 reduction (where OpenCV averages 2x2 blocks).
OPENCV_INTER_LINEAR = {
    ("astronaut", 800, 800): "d7d667456666a385",  # 512x512, up (the Suite's 800 face)
    ("coffee", 200, 200): "942c7c4579ebffdd",  # 400x600, down (the 200 face)
    ("chelsea", 37, 111): "acb2de22234847a0",  # 300x451, down to odd sizes
    ("astronaut", 256, 256): "04dfc661f6b4ea61",  # 512x512, exactly 2:1
    ("grace_hopper", 480, 854): "56b8367ebc1300b2",  # 600x512, down one axis, up the other
}


def _still(name: str) -> np.ndarray:
    with Image.open(builtin.still_path(name)) as img:
        return np.asarray(img.convert("RGB"))


@pytest.mark.parametrize("case", list(OPENCV_INTER_LINEAR))
def test_resize_is_opencvs_inter_linear_bit_for_bit(case):
    import hashlib

    name, h, w = case
    out = V.resize_bilinear(_still(name), h, w)
    assert out.shape == (h, w, 3) and out.dtype == np.uint8
    assert hashlib.sha256(out.tobytes()).hexdigest()[:16] == OPENCV_INTER_LINEAR[case]


def test_resize_by_hand_and_refusals():
    """A 2x3 image to 3x5 (OpenCV's output, checked by hand: column 1 reads columns 0 and 1 at
    weights 1229/2048 and 819/2048, row 1 both rows at 1024/2048, rounded in fixed point)."""
    a = np.zeros((2, 3, 3), np.uint8)
    a[..., 0] = [[0, 255, 10], [100, 7, 200]]
    a[..., 1] = 255 - a[..., 0]
    out = V.resize_bilinear(a, 3, 5)
    assert out[..., 0].tolist() == [[0, 102, 255, 108, 10], [50, 82, 131, 115, 105], [100, 63, 7, 123, 200]]
    assert out[..., 1].tolist() == [
        [255, 153, 0, 147, 245],
        [205, 173, 124, 140, 150],
        [155, 192, 248, 132, 55],
    ]
    assert V.resize_bilinear(a, 1, 2)[..., 0].tolist() == [[70, 111]]
    with pytest.raises(ValueError, match="uint8"):
        V.resize_bilinear(a.astype(np.float32), 3, 5)
    with pytest.raises(ValueError, match="output size >= 1"):
        V.resize_bilinear(a, 0, 5)
    with pytest.raises(ValueError, match="resize"):
        V.fit_square(Image.fromarray(a), 8, "stretch", "bicubic")


def test_resize_agrees_with_an_installed_opencv():
    """Where OpenCV is installed (it is no dependency of sarl), more sizes against it."""
    cv2 = pytest.importorskip("cv2")
    frame = _still("coffee")
    for h, w in [(800, 800), (200, 200), (84, 84), (1, 1), (3, 999), (200, 300), (800, 1200)]:
        expected = cv2.resize(frame, (w, h), interpolation=cv2.INTER_LINEAR)
        np.testing.assert_array_equal(V.resize_bilinear(frame, h, w), expected)


def test_skybox_frames_take_the_suites_resize_and_pasted_frames_pils():
    """Frames for the skybox are resized without antialiasing (the Suite's); frames to paste
    with PIL's bilinear, which antialiases when it downscales."""
    photo = _still("coffee")  # 400x600
    img = Image.fromarray(photo)
    suite = V.fit_square(img, 84, "stretch")
    np.testing.assert_array_equal(suite, V.resize_bilinear(photo, 84, 84))
    pil = V.fit_square(img, 84, "stretch", "antialiased")
    np.testing.assert_array_equal(pil, np.asarray(img.resize((84, 84), Image.Resampling.BILINEAR)))
    assert np.abs(suite.astype(int) - pil).mean() > 2  # a 5-7x reduction: aliasing differs


def test_bad_source_and_counts():
    with pytest.raises(ValueError, match="builtin"):
        B.load_videos("youtube", "train", SIZE)
    with pytest.raises(ValueError, match="split"):
        B.load_videos("builtin", "test", SIZE)
    with pytest.raises(ValueError, match="built-in training"):
        B.load_videos("builtin", "train", SIZE, num_train_videos=len(builtin.BUILTIN_TRAIN) + 1)
    assert B.load_videos("none", "train", SIZE) == []


# --------------------------------------------------------------------------------------------
# DAVIS
# --------------------------------------------------------------------------------------------


def test_davis_loader_reads_train_and_eval(davis_root):
    train = B.load_videos("davis", "train", SIZE, video_dir=str(davis_root))
    unseen = B.load_videos("davis", "unseen", SIZE, video_dir=str(davis_root))
    assert [v.name for v in train] == ["bear", "bmx-bumps"]
    assert [v.name for v in unseen] == list(B.DAVIS_EVAL_VIDEOS)
    frames = train[0].frames
    assert frames.shape == (3, SIZE, SIZE, 3) and frames.dtype == np.uint8
    # By default the whole jpg is stretched to the square (as the Distracting Control Suite) by
    # the Suite's resize; with framing="crop" it is its centre square; resize="antialiased" is
    # PIL's bilinear.
    with Image.open(davis_root / "JPEGImages" / "480p" / "bear" / "00000.jpg") as img:
        decoded = np.asarray(img.convert("RGB"))
        pil = np.asarray(img.convert("RGB").resize((SIZE, SIZE), Image.Resampling.BILINEAR))
    whole = V.resize_bilinear(decoded, SIZE, SIZE)
    np.testing.assert_array_equal(frames[0], whole)
    cropped = B.load_videos("davis", "train", SIZE, video_dir=str(davis_root), framing="crop")[0].frames
    np.testing.assert_array_equal(cropped[0], V.resize_bilinear(decoded[:, 8:32], SIZE, SIZE))
    assert np.abs(cropped[0].astype(int) - whole.astype(int)).mean() > 10
    antialiased = B.load_videos("davis", "train", SIZE, video_dir=str(davis_root), resize="antialiased")
    np.testing.assert_array_equal(antialiased[0].frames[0], pil)
    one = B.load_videos("davis", "train", SIZE, video_dir=str(davis_root), num_train_videos=1)
    assert [v.name for v in one] == ["bear"]


def test_davis_env_var_and_more_train_videos(davis_root, monkeypatch):
    monkeypatch.setenv(B.DAVIS_ENV_VAR, str(davis_root))
    _write_jpgs(davis_root / "JPEGImages" / "480p" / "zebra", 2, seed=99)
    _write_jpgs(davis_root / "JPEGImages" / "480p" / "camel-extra", 2, seed=98)
    names = [v.name for v in B.load_videos("davis", "train", SIZE, num_train_videos=4)]
    # Extra training videos: sorted folder order, never an evaluation video.
    assert names == ["bear", "bmx-bumps", "camel-extra", "zebra"]
    with pytest.raises(FileNotFoundError, match="num_train_videos=5"):
        B.load_videos("davis", "train", SIZE, num_train_videos=5)


def test_davis_errors(davis_root, tmp_path, monkeypatch):
    monkeypatch.delenv(B.DAVIS_ENV_VAR, raising=False)
    with pytest.raises(FileNotFoundError, match=B.DAVIS_ENV_VAR):
        B.load_videos("davis", "train", SIZE)
    missing = tmp_path / "nowhere"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        B.load_videos("davis", "train", SIZE, video_dir=str(missing))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="JPEGImages/480p"):
        B.load_videos("davis", "unseen", SIZE, video_dir=str(empty))
    jpeg = davis_root / "JPEGImages" / "480p"
    for name in ("judo", "pigs"):
        for f in (jpeg / name).iterdir():
            f.unlink()
        (jpeg / name).rmdir()
    with pytest.raises(FileNotFoundError) as err:
        B.load_videos("davis", "unseen", SIZE, video_dir=str(davis_root))
    assert "'judo'" in str(err.value) and "'pigs'" in str(err.value) and "2 video(s)" in str(err.value)
    # The training split does not need the evaluation videos.
    assert len(B.load_videos("davis", "train", SIZE, video_dir=str(davis_root))) == 2
    bad = jpeg / "bear" / "00001.jpg"
    bad.write_bytes(b"this is not a jpeg")
    video = B.load_videos("davis", "train", SIZE, video_dir=str(davis_root))[0]
    V.clear_cache()
    with pytest.raises(ValueError, match=str(bad)):
        _ = video.frames


# --------------------------------------------------------------------------------------------
# folder
# --------------------------------------------------------------------------------------------


def test_folder_source_sorted_split_with_mp4(tmp_path):
    import imageio_ffmpeg

    root = tmp_path / "videos"
    _write_jpgs(root / "a_frames", 2, seed=1)
    _write_jpgs(root / "c_frames", 3, seed=2)
    writer = imageio_ffmpeg.write_frames(str(root / "b_clip.mp4"), (32, 32), fps=10, macro_block_size=16)
    writer.send(None)
    for i in range(5):
        writer.send(np.full((32, 32, 3), 40 * i, dtype=np.uint8))
    writer.close()
    (root / "notes.txt").write_text("ignored")
    train = B.load_videos("folder", "train", SIZE, video_dir=str(root), num_train_videos=2)
    unseen = B.load_videos("folder", "unseen", SIZE, video_dir=str(root), num_train_videos=2)
    assert [v.name for v in train] == ["a_frames", "b_clip"]
    assert [v.name for v in unseen] == ["c_frames"]
    clip = train[1].frames
    assert clip.shape == (5, SIZE, SIZE, 3)
    assert abs(int(clip[3].mean()) - 120) <= 6  # decoded grey levels survive the codec
    assert unseen[0].frames.shape == (3, SIZE, SIZE, 3)
    with pytest.raises(ValueError, match="at least 4"):
        B.load_videos("folder", "train", SIZE, video_dir=str(root), num_train_videos=3)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        B.load_videos("folder", "train", SIZE, video_dir=str(tmp_path / "missing"))


# --------------------------------------------------------------------------------------------
# compositing maths
# --------------------------------------------------------------------------------------------


def test_compositor_blends_sky_planes_and_keeps_agent():
    # geoms: 0 plane (floor), 1 box (agent); objtype 5 = geom, 18 = tendon (agent too).
    comp = Compositor(_Model([0, 6]), ground_alpha=0.25)
    seg = np.array([[[-1, -1], [0, 5]], [[1, 5], [3, 18]]], dtype=np.int32)
    rgb = np.full((2, 2, 3), 200, dtype=np.uint8)
    bg = np.full((2, 2, 3), 40, dtype=np.uint8)
    np.testing.assert_allclose(comp.weights(seg), [[0.0, 0.25], [1.0, 1.0]])
    out = comp.composite(rgb, seg, bg)
    assert out.dtype == np.uint8
    assert (out[0, 0] == 40).all()  # sky -> background
    assert (out[0, 1] == 80).all()  # floor: 0.25 * 200 + 0.75 * 40
    assert (out[1] == 200).all()  # agent (geom and tendon) untouched
    np.testing.assert_array_equal(comp.background_mask(seg), [[True, True], [False, False]])
    opaque = Compositor(_Model([0, 6]), ground_alpha=1.0).composite(rgb, seg, bg)
    assert (opaque[0, 1] == 200).all() and (opaque[0, 0] == 40).all()
    with pytest.raises(ValueError, match="ground_alpha"):
        Compositor(_Model([0]), ground_alpha=1.5)
