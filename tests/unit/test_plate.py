"""solvers.plate: actor masks, the masked temporal median, inpainting, camera motion, the plate cache.

All inputs are synthetic (no footage, no models): known-answer tests in the house style.
"""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from solvers.errors import FootageError, SolverInputError  # noqa: E402
from solvers.io import video  # noqa: E402
from solvers.plate.build import PlateBuild, PlateOptions, build_plate  # noqa: E402
from solvers.plate.camera import detect_camera_motion  # noqa: E402
from solvers.plate.frames import FootageFrames  # noqa: E402
from solvers.plate.inpaint import InpaintMethod, hole_psnr, hole_ssim, inpaint  # noqa: E402
from solvers.plate.masks import MaskOptions, actor_mask, actor_masks  # noqa: E402
from solvers.plate.sequence import (  # noqa: E402
    PLATE_MANIFEST_NAME,
    PlateSequenceJob,
    keep_footage_outside,
    plate_cache_dir,
    plate_cache_key,
    plate_frame_name,
)


# ------------------------------------------------------------------------------------------ helpers
def textured(h, w, seed=0):
    """(h, w, 3) uint8 background with structure at several scales (smoothed noise + gradient)."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (h, w, 3)), (0, 0), 2.0)
    y, x = np.mgrid[0:h, 0:w]
    img = 110 + 50 * noise / noise.std() + 30 * np.sin(x / 9.0)[..., None] + 20 * (y / h)[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def regular(h, w):
    """(h, w, 3) uint8 smooth, periodic background: horizontal stripes (period 12 px) on a gradient."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    g = 110 + 45 * np.sin(2 * np.pi * y / 12.0) + 40 * x / w
    return np.clip(np.rint(np.stack([0.9 * g, g, 1.05 * g], axis=2)), 0, 255).astype(np.uint8)


def occluded_clip(n=24, h=48, w=80, still=None, seed=0):
    """A static background, a 14x30 block sweeping left to right, and optionally a still block.

    Returns (frames (n, h, w, 3) uint8, masks (n, h, w) bool, background (h, w, 3) uint8).
    ``still`` = (y0, y1, x0, x1) is covered (and masked) in every frame: never seen.
    """
    bg = textured(h, w, seed)
    frames = np.repeat(bg[None], n, axis=0)
    masks = np.zeros((n, h, w), bool)
    for t in range(n):
        x0 = round(t * (w - 14) / (n - 1))
        frames[t, 10:40, x0 : x0 + 14] = (20, 200, 40)
        masks[t, 8:42, max(0, x0 - 2) : x0 + 16] = True
        if still is not None:
            y0, y1, xa, xb = still
            frames[t, y0:y1, xa:xb] = (250, 0, 250)
            masks[t, y0:y1, xa:xb] = True
    return frames, masks, bg


def lower_median_brute(frames, masks, s=0, e=None):
    """Lower median of the unmasked samples per pixel-channel, and the seen count (NaN-sort)."""
    f = frames[s:e].astype(np.float64)
    m = masks[s:e]
    f[np.broadcast_to(m[..., None], f.shape)] = np.nan
    srt = np.sort(f, axis=0)  # NaN last
    seen = (~m).sum(axis=0)
    k = np.maximum((seen - 1) // 2, 0)
    med = np.take_along_axis(srt, np.broadcast_to(k[None, ..., None], (1, *f.shape[1:])), axis=0)[0]
    return med, seen


# ------------------------------------------------------------------------------------------ median
@pytest.mark.parametrize("window_s", [None, 0.2])
@pytest.mark.parametrize("memory_mb", [1, 64])
@pytest.mark.parametrize("threads", [1, 2])
def test_masked_median_is_the_exact_lower_median(window_s, memory_mb, threads):
    """The 255/0 substitution gives the exact lower median of the unmasked samples.

    In every band layout (memory_mb=1 forces 3 row bands here), global and windowed.
    """
    rng = np.random.default_rng(1)
    n, h, w = 61, 23, 620  # 1 MiB holds 9 rows of 61 x 620 x 3 samples: 3 bands
    frames = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    frames[:, :3] = 0  # ties with the substitutes
    frames[:, 3:6] = 255
    masks = rng.random((n, h, w)) < np.linspace(0.0, 0.97, w)[None, None, :]
    opts = PlateOptions(window_s=window_s, keyframe_s=0.1, detect_camera=False, memory_mb=memory_mb,
                           threads=threads)  # fmt: skip
    job = PlateBuild(frames, masks, fps=30.0, options=opts)
    res = job.run()
    med, seen = lower_median_brute(frames, masks)
    np.testing.assert_array_equal(res.seen, seen)
    ok = seen > 0
    np.testing.assert_array_equal(res.plate[ok], med[ok].astype(np.uint8))
    keys, wins = job.windows()
    if window_s is None:
        assert res.key_plates is None and keys.size == 0
        return
    assert res.key_plates is not None and len(keys) == len(wins) >= 3
    for j, (s, e) in enumerate(wins):
        med_w, seen_w = lower_median_brute(frames, masks, s, e)
        okw = seen_w > 0
        np.testing.assert_array_equal(res.key_plates[j][okw], med_w[okw].astype(np.uint8))
        # Where the window saw nothing, the keyframe takes the global plate.
        np.testing.assert_array_equal(res.key_plates[j][~okw], res.plate[~okw])
        np.testing.assert_array_equal(res.frame(int(keys[j])), res.key_plates[j])


def test_static_scene_recovers_the_background_exactly_where_seen():
    frames, masks, bg = occluded_clip()
    res = build_plate(frames, masks, fps=30.0)
    assert res.seen_fraction == 1.0 and res.inpainted_fraction == 0.0
    np.testing.assert_array_equal(res.plate, bg)
    assert res.static and res.frame(5) is not None
    np.testing.assert_array_equal(res.frame(23), bg)
    assert res.camera is not None and not res.camera.moving


def test_actor_leaking_outside_its_mask_in_a_few_frames_is_voted_out():
    """The median tolerates an actor the mask misses in a minority of frames (lost poses)."""
    frames, masks, bg = occluded_clip(n=25)
    masks[3:8] = False  # five frames with no mask at all
    res = build_plate(frames, masks, fps=30.0)
    np.testing.assert_array_equal(res.plate, bg)


@pytest.mark.parametrize("method", ["EXEMPLAR", "TELEA", "NS", "FSR_FAST", "SHIFTMAP"])
def test_never_seen_pixels_are_inpainted(method):
    """A block covered in every frame is filled spatially, close to the truth on a regular background.

    The PSNR bounds in the hole sit under the measured values (EXEMPLAR 68.7 dB, FSR_FAST 49.1,
    SHIFTMAP 21.2, NS 20.8, TELEA 20.0 on this case): the exemplar fill copies the stripes.
    """
    bound = {"EXEMPLAR": 50.0, "FSR_FAST": 40.0, "SHIFTMAP": 17.0, "NS": 17.0, "TELEA": 17.0}[method]
    n, h, w = 12, 64, 96
    bg = regular(h, w)
    frames = np.repeat(bg[None], n, axis=0)
    masks = np.zeros((n, h, w), bool)
    frames[:, 24:40, 40:52] = 0
    masks[:, 24:40, 40:52] = True
    res = build_plate(frames, masks, fps=30.0, options=PlateOptions(inpaint=method, detect_camera=False))
    hole = masks[0]
    np.testing.assert_array_equal(res.inpainted, hole)
    np.testing.assert_array_equal(res.seen[hole], 0)
    np.testing.assert_array_equal(res.plate[~hole], bg[~hole])
    assert hole_psnr(res.plate, bg, hole) > bound
    assert hole_ssim(res.plate, bg, hole) > 0.5


def test_windowed_plate_follows_a_lighting_ramp():
    """A slow global brightening: the windowed plate tracks it, the global median does not."""
    n, h, w = 90, 24, 32
    bg = textured(h, w).astype(np.float64)
    gain = np.linspace(0.8, 1.2, n)
    frames = np.clip(np.rint(bg[None] * gain[:, None, None, None]), 0, 255).astype(np.uint8)
    masks = np.zeros((n, h, w), bool)
    glob = build_plate(frames, masks, fps=30.0, options=PlateOptions(detect_camera=False))
    win = build_plate(frames, masks, fps=30.0, options=PlateOptions(window_s=0.5, detect_camera=False))
    err_g = np.mean([np.abs(glob.frame(t).astype(float) - frames[t]).mean() for t in range(n)])
    err_w = np.mean([np.abs(win.frame(t).astype(float) - frames[t]).mean() for t in range(n)])
    assert err_w < 0.25 * err_g
    assert not win.static and len(win.keyframes) == 4  # frames 0, 30, 60, 89


# ------------------------------------------------------------------------------------------ masks
def test_actor_masks_hysteresis_margin_and_extra():
    h, w = 40, 64  # image; the probabilities come at mask_scale 0.5
    prob = np.zeros((20, 32), np.uint8)
    prob[4:12, 4:10] = 200  # strong blob
    prob[12:16, 4:10] = 80  # weak, touching the strong one: kept
    prob[4:10, 22:28] = 80  # weak-only blob: dropped
    extra = np.zeros((h, w), bool)
    extra[30:34, 50:54] = True
    m0 = actor_mask(prob, (w, h), options=MaskOptions(margin_px=0))
    assert m0[10, 14] and m0[26, 14]  # strong and weak-attached parts (image pixels)
    assert not m0[14, 50]  # the weak-only blob
    assert not m0[31, 51]
    m = actor_mask(prob, (w, h), extra=extra, options=MaskOptions(margin_px=3))
    assert m[31, 51] and m[30 - 3, 51] and not m[30 - 5, 51]  # extra, dilated by 3 px
    assert m0.sum() < m.sum()
    seq = actor_masks(np.stack([prob, np.zeros_like(prob)]), (w, h), extra=np.stack([extra, extra]))
    assert len(seq) == 2 and seq.array().shape == (2, h, w)
    np.testing.assert_array_equal(seq[0], actor_mask(prob, (w, h), extra=extra))
    assert seq[1].any() and not seq[1][10, 14]  # only the extra mask
    assert seq.options.margin_for((w, h)) == round(0.01 * 64, 1)


def test_actor_masks_reject_bad_input():
    prob = np.zeros((3, 20, 32), np.uint8)
    with pytest.raises(SolverInputError, match="uint8"):
        actor_masks(prob.astype(np.float32), (64, 40))
    with pytest.raises(SolverInputError, match="aspect ratio"):
        actor_masks(prob, (40, 64))
    with pytest.raises(SolverInputError, match="have 2 frames but the person masks have 3"):
        actor_masks(prob, (64, 40), extra=np.zeros((2, 40, 64), bool))
    with pytest.raises(SolverInputError, match=r"\(H, W\) = \(40, 64\)"):
        actor_masks(prob, (64, 40), extra=np.zeros((3, 20, 32), bool))
    with pytest.raises(SolverInputError, match="low <= high"):
        MaskOptions(low=0.6, high=0.5)


# ------------------------------------------------------------------------------------------ inpaint
@pytest.mark.parametrize("method", list(InpaintMethod))
def test_inpaint_touches_only_the_hole(method):
    img = regular(40, 48)
    hole = np.zeros((40, 48), bool)
    hole[15:22, 20:27] = True
    hole[2:5, 2:5] = True  # a second component at the border
    src = img.copy()
    src[hole] = 0
    out = inpaint(src, hole, method)
    np.testing.assert_array_equal(out[~hole], img[~hole])
    assert out[hole].mean() > 40  # filled, not left black


def test_exemplar_continues_stripes_through_a_person_shaped_hole():
    img = regular(96, 96)
    hole = np.zeros((96, 96), np.uint8)
    cv2.ellipse(hole, (48, 48), (10, 28), 0, 0, 360, 1, -1)
    cv2.circle(hole, (48, 14), 7, 1, -1)
    hole = hole > 0
    out = inpaint(img, hole, "EXEMPLAR")
    assert hole_psnr(out, img, hole) > 40.0


def test_exemplar_falls_back_to_a_smooth_fill_without_complete_source_patches(caplog):
    img = regular(14, 14)
    hole = np.ones((14, 14), bool)
    hole[0, :] = hole[-1, :] = hole[:, 0] = hole[:, -1] = False  # a 1-px frame of known pixels
    out = inpaint(img, hole, "EXEMPLAR", patch_size=5)
    assert "smooth fill" in caplog.text
    np.testing.assert_array_equal(out[~hole], img[~hole])
    assert np.all(out[hole] > 0)


def test_inpaint_rejects_bad_input():
    img = regular(16, 16)
    with pytest.raises(SolverInputError, match="available: EXEMPLAR"):
        inpaint(img, np.zeros((16, 16), bool), "MAGIC")
    with pytest.raises(SolverInputError, match="hole mask"):
        inpaint(img, np.zeros((8, 8), bool))
    with pytest.raises(SolverInputError, match="odd"):
        inpaint(img, np.zeros((16, 16), bool), patch_size=8)
    with pytest.raises(FootageError, match="whole image"):
        inpaint(img, np.ones((16, 16), bool))


def test_hole_metrics():
    a = regular(32, 32)
    hole = np.zeros((32, 32), bool)
    hole[8:16, 8:16] = True
    assert hole_psnr(a, a, hole) == math.inf
    assert hole_ssim(a, a, hole) == pytest.approx(1.0)
    b = a.copy()
    b[hole] = np.clip(b[hole].astype(int) + 10, 0, 255).astype(np.uint8)
    assert hole_psnr(b, a, hole) == pytest.approx(10 * math.log10(255**2 / 100), abs=0.3)


# ------------------------------------------------------------------------------------------ camera
def scene(h, w, seed=3):
    """A large textured world (blobs at several scales) to cut camera views from."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3))
    for sigma, amp in ((1.0, 40), (3.0, 60), (8.0, 60)):
        n = cv2.GaussianBlur(rng.normal(0, 1, (h, w, 3)), (0, 0), sigma)
        img += amp * n / n.std()
    return np.clip(128 + img, 0, 255).astype(np.uint8)


def test_camera_motion_detects_a_pan_and_not_a_static_camera():
    rng = np.random.default_rng(4)
    world = scene(200, 400)
    n, h, w = 20, 160, 240
    pan = np.stack([world[20 : 20 + h, 2 * t : 2 * t + w] for t in range(n)])  # 2 px/frame to the left
    static = np.stack(
        [np.clip(world[20 : 20 + h, 40 : 40 + w] + rng.normal(0, 2, (h, w, 3)), 0, 255).astype(np.uint8)
         for _ in range(n)]
    )  # fmt: skip
    masks = np.zeros((n, h, w), bool)
    for t in range(n):  # a moving "actor" painted over both clips and masked
        x = 10 + 8 * t
        pan[t, 40:120, x : x + 30] = 255 - pan[t, 40:120, x : x + 30]
        static[t, 40:120, x : x + 30] = 255 - static[t, 40:120, x : x + 30]
        masks[t, 36:124, x - 4 : x + 34] = True
    moving = detect_camera_motion(pan, masks)
    assert moving.moving
    assert moving.drift_px == pytest.approx(2.0 * (n - 1), rel=0.05)
    assert moving.median_px_per_frame == pytest.approx(2.0, rel=0.05)
    assert moving.per_frame_px.shape == (n - 1,) and moving.n_failed == 0
    assert moving.warning is not None and moving.warning.startswith("the camera moves (38 px over the clip)")
    still = detect_camera_motion(static, masks)
    assert not still.moving and still.drift_px < 0.5 and still.warning is None
    # The plate build measures the same during its first pass.
    res = build_plate(pan, masks, fps=30.0)
    assert res.camera is not None and res.camera.moving
    assert any(wm.startswith("the camera moves") for wm in res.warnings)


def test_camera_motion_rejects_bad_input():
    f = np.zeros((3, 16, 16, 3), np.uint8)
    with pytest.raises(SolverInputError, match="at least 2 frames"):
        detect_camera_motion(f[:1])
    with pytest.raises(SolverInputError, match="2 masks for 3 frames"):
        detect_camera_motion(f, np.zeros((2, 16, 16), bool))


def test_camera_motion_on_a_textureless_clip_warns():
    f = np.full((4, 32, 32, 3), 90, np.uint8)
    res = detect_camera_motion(f)
    assert not res.moving and res.n_failed == 3
    assert res.warning is not None and "could not be measured" in res.warning


# ------------------------------------------------------------------------------------------ bad input
def test_build_rejects_mismatched_input():
    frames, masks, _ = occluded_clip(n=6)
    with pytest.raises(SolverInputError, match="5 actor masks for 6 frames"):
        build_plate(frames, masks[:5], fps=30.0)
    with pytest.raises(SolverInputError, match="actor mask 0 is"):
        build_plate(frames, masks[:, :-1], fps=30.0)
    odd = [f for f in frames]
    odd[3] = odd[3][:-2]
    with pytest.raises(SolverInputError, match="frame 3 is 80x46 but frame 0 is 80x48"):
        build_plate(odd, masks, fps=30.0)
    with pytest.raises(SolverInputError, match="uint8"):
        build_plate(frames.astype(np.float32), masks, fps=30.0)
    with pytest.raises(SolverInputError, match="positive"):
        build_plate(frames, masks, fps=0.0)
    with pytest.raises(SolverInputError, match="window_s"):
        PlateOptions(window_s=-1.0)
    with pytest.raises(SolverInputError, match="available: EXEMPLAR"):
        PlateOptions(inpaint="MAGIC")
    with pytest.raises(SolverInputError, match="'jpg' or 'png'"):
        PlateOptions(image_format="tiff")
    seq = actor_masks(np.zeros((6, 24, 40), np.uint8), (160, 96))
    with pytest.raises(SolverInputError, match="actor masks are for 160x96 footage"):
        build_plate(frames, seq, fps=30.0)


def test_everything_masked_in_every_frame_is_a_clear_error():
    frames, masks, _ = occluded_clip(n=5)
    with pytest.raises(FootageError, match=r"covers every pixel .* no background"):
        build_plate(frames, np.ones_like(masks), fps=30.0)


def test_a_mostly_hidden_background_warns():
    frames, masks, _ = occluded_clip(n=5, still=(0, 48, 0, 48))
    res = build_plate(frames, masks, fps=30.0, options=PlateOptions(inpaint="TELEA"))
    assert any("never visible" in wm for wm in res.warnings)


# ------------------------------------------------------------------------------------------ cache
def fake_footage(tmp_path, frames, digest="ab" * 32):
    """Write frames as a footage cache folder (JPEG q95) and describe it like import_footage does."""
    d = tmp_path / "footage" / f"{digest}-v1-jpg95"
    d.mkdir(parents=True)
    for i, f in enumerate(frames, start=1):
        assert cv2.imwrite(str(d / video.frame_name(i)), f, [cv2.IMWRITE_JPEG_QUALITY, 95])
    n, h, w, _ = frames.shape
    return video.FootageInfo(
        path=tmp_path / "clip.mp4", hash=digest, width=w, height=h, fps=30.0, n_frames=n, frames_dir=d,
        first_frame=d / video.frame_name(1), rotation=0, vfr=False,
    )  # fmt: skip


def snapshot(folder):
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in sorted(folder.iterdir())}


def test_plate_sequence_is_cached_and_reused(tmp_path):
    frames, masks, bg = occluded_clip(n=8)
    info = fake_footage(tmp_path, frames)
    root = tmp_path / "plates"
    seq = PlateSequenceJob(info, masks, cache_root=root).run()
    assert not seq.cached and seq.n_frames == 8
    assert seq.frames_dir == plate_cache_dir(info.hash, seq.key, cache_root=root)
    assert seq.frames_dir.name == f"{info.hash}-{seq.key}"
    assert sorted(p.name for p in root.iterdir()) == [seq.frames_dir.name]  # no temporary left
    names = sorted(p.name for p in seq.frames_dir.iterdir())
    assert names == [plate_frame_name(i) for i in range(1, 9)] + [PLATE_MANIFEST_NAME]
    assert seq.first_frame == seq.frames_dir / "frame_000001.jpg"
    plate1 = cv2.imread(str(seq.first_frame)).astype(float)
    err = np.abs(plate1 - bg).mean(axis=2)  # footage and plate are JPEG q95 of a noisy texture
    assert err.mean() < 12.0
    assert err[10:40].mean() < 1.5 * err[40:].mean() + 2.0  # no trace of the occluder's sweep
    last = seq.frames_dir / plate_frame_name(8)
    assert last.read_bytes() == seq.first_frame.read_bytes()
    before = snapshot(seq.frames_dir)

    again = PlateSequenceJob(info, masks, cache_root=root).run()
    assert again.cached and again.key == seq.key and again.frames_dir == seq.frames_dir
    assert snapshot(seq.frames_dir) == before  # nothing rewritten
    assert again.seen_fraction == seq.seen_fraction and again.camera == seq.camera

    other = PlateSequenceJob(info, masks, cache_root=root, options=PlateOptions(image_format="png")).run()
    assert not other.cached and other.key != seq.key
    assert other.first_frame.suffix == ".png"
    moved = masks.copy()
    moved[0, 0, 0] = not moved[0, 0, 0]
    assert plate_cache_key(moved) != plate_cache_key(masks)


def test_plate_sequence_key_of_actor_masks_hashes_their_inputs(tmp_path):
    frames, _, _ = occluded_clip(n=4)
    info = fake_footage(tmp_path, frames)
    probs = np.zeros((4, 24, 40), np.uint8)
    probs[:, 5:15, 10:17] = 255
    a = actor_masks(probs, (80, 48))
    b = actor_masks(probs, (80, 48), options=MaskOptions(margin_px=5))
    assert plate_cache_key(a) == plate_cache_key(actor_masks(probs.copy(), (80, 48)))
    assert plate_cache_key(a) != plate_cache_key(b)
    seq = PlateSequenceJob(info, a, cache_root=tmp_path / "plates").run()
    assert seq.n_frames == 4 and not seq.cached
    with pytest.raises(SolverInputError, match="3 actor masks for 4 footage frames"):
        PlateSequenceJob(info, a.array()[:3], cache_root=tmp_path / "plates").run()


def test_windowed_sequence_writes_one_image_per_frame(tmp_path):
    frames, masks, _ = occluded_clip(n=10)
    frames = np.clip(frames.astype(int) + np.arange(10)[:, None, None, None] * 3, 0, 255).astype(np.uint8)
    info = fake_footage(tmp_path, frames)
    opts = PlateOptions(window_s=0.1, keyframe_s=0.1, image_format="png")
    seq = PlateSequenceJob(info, masks, cache_root=tmp_path / "plates", options=opts).run()
    files = sorted(seq.frames_dir.glob("frame_*.png"))
    assert len(files) == 10 and len({os.stat(p).st_ino for p in files}) == 10
    first, last = (cv2.imread(str(p)).astype(float).mean() for p in (files[0], files[-1]))
    assert last - first > 15  # follows the brightening (3 levels a frame)


def test_missing_footage_frame_is_a_footage_error(tmp_path):
    frames, masks, _ = occluded_clip(n=4)
    info = fake_footage(tmp_path, frames)
    (info.frames_dir / video.frame_name(3)).unlink()
    with pytest.raises(FootageError, match="import the footage again"):
        PlateSequenceJob(info, masks, cache_root=tmp_path / "plates").run()
    assert not any(Path(tmp_path / "plates").glob(".part-*"))


def test_plate_cache_dir_rejects_non_hex_names(tmp_path):
    with pytest.raises(SolverInputError, match="hex"):
        plate_cache_dir("../etc", "abc", cache_root=tmp_path)


# ------------------------------------------------------------------------------------------ keep footage
def test_keep_footage_outside_replaces_only_the_actor():
    frame = textured(60, 80, seed=1)
    plate = textured(60, 80, seed=2)
    mask = np.zeros((60, 80), bool)
    mask[10:50, 20:60] = True
    out = keep_footage_outside(frame, plate, mask, feather_px=2.0)
    np.testing.assert_array_equal(out[~mask], frame[~mask])  # the soft edge stays inside the mask
    np.testing.assert_array_equal(out[20:40, 30:50], plate[20:40, 30:50])  # the inside is the plate
    edge = out[10:50, 20].astype(int) - frame[10:50, 20]
    assert np.abs(edge).max() < np.abs(plate[10:50, 20].astype(int) - frame[10:50, 20]).max()
    np.testing.assert_array_equal(keep_footage_outside(frame, plate, np.zeros_like(mask)), frame)
    with pytest.raises(SolverInputError):
        keep_footage_outside(frame, plate[:30], mask)


def test_keep_footage_changes_the_cache_key():
    assert PlateOptions(keep_footage=True).tag() != PlateOptions().tag()


# ------------------------------------------------------------------------------------------ output size
def big_clip(n=8, h=256, w=384):
    """A textured background and a 56x150 block sweeping across it, with its pose-pass probabilities.

    Returns (frames (n, h, w, 3) uint8, probs (n, h/4, w/4) uint8 at mask_scale 0.25, background).
    """
    bg = textured(h, w, seed=5)
    frames = np.repeat(bg[None], n, axis=0)
    probs = np.zeros((n, h // 4, w // 4), np.uint8)
    for t in range(n):
        x0 = round(t * (w - 56) / (n - 1))
        frames[t, 60:210, x0 : x0 + 56] = (20, 200, 40)
        probs[t, 15:53, x0 // 4 : (x0 + 56) // 4] = 255
    return frames, probs, bg


def test_actor_masks_at_a_smaller_size_scale_the_margin():
    """Masks made at an eighth of the footage cover what the footage-size masks cover (#12 point 10)."""
    _, probs, _ = big_clip()
    full = actor_masks(probs, (384, 256), options=MaskOptions(margin_px=16))
    small = actor_masks(probs, (48, 32), options=MaskOptions(margin_px=16), footage_size=(384, 256))
    assert small.margin_px == pytest.approx(2.0) and full.margin_px == 16.0
    assert small[0].shape == (32, 48)
    down = cv2.resize(full[3].astype(np.float32), (48, 32), interpolation=cv2.INTER_AREA) > 0.5
    inter, union = (down & small[3]).sum(), (down | small[3]).sum()
    assert inter / union > 0.85, inter / union
    auto = actor_masks(probs, (48, 32), footage_size=(384, 256))
    assert auto.margin_px == pytest.approx(MaskOptions().margin_for((384, 256)) / 8)
    assert plate_cache_key(auto) != plate_cache_key(actor_masks(probs, (48, 32)))
    with pytest.raises(SolverInputError, match="its size or smaller"):
        actor_masks(probs, (768, 512), footage_size=(384, 256))


def test_plate_cache_key_names_the_size():
    _, masks, _ = occluded_clip(n=4)
    keys = {plate_cache_key(masks, size=s) for s in ((80, 48), (40, 24), (40, 23))}
    assert len(keys) == 3
    assert plate_cache_key(masks) == plate_cache_key(masks, size=(80, 48))  # the masks' own size


def test_plate_sequence_at_the_output_size(tmp_path, monkeypatch):
    """A plate asked at the render's size is built there: frames, masks, files (#12 point 10).

    The footage is decoded at a reduced JPEG scale (a quarter of the pixels here) and downscaled with
    INTER_AREA; the plate matches the footage-size plate downscaled, the actor is gone from it with
    ``keep_footage`` (its feather scaled: an unscaled 6 px feather erodes 12 px, more than the whole
    13 px wide mask, and leaves the block in), and it sits in its own cache folder.
    """
    frames, probs, bg = big_clip()
    info = fake_footage(tmp_path, frames)
    root = tmp_path / "plates"
    opts = PlateOptions(keep_footage=True, image_format="png")  # JPEG's 4:2:0 chroma aside
    decoded = []
    imdecode = cv2.imdecode

    def counting(data, flags):
        img = imdecode(data, flags)
        decoded.append(img.shape[0] * img.shape[1])
        return img

    monkeypatch.setattr(cv2, "imdecode", counting)
    mo = MaskOptions(margin_px=24)  # 3 px at 48x32, past the scaled feather's 2 px erosion
    small_masks = actor_masks(probs, (48, 32), options=mo, footage_size=(384, 256))
    job = PlateSequenceJob(info, small_masks, options=opts, cache_root=root, size=(48, 32))
    assert job.frames[0].shape == (32, 48, 3) and job.scale == 0.125
    decoded.clear()
    small = job.run()
    small_px = sum(decoded)
    decoded.clear()
    full_masks = actor_masks(probs, (384, 256), options=mo)
    full = PlateSequenceJob(info, full_masks, options=opts, cache_root=root).run()
    full_px = sum(decoded)
    assert small_px <= full_px / 4  # 1/2-scale JPEG decodes: a quarter of the pixels
    assert small.frames_dir != full.frames_dir and small.key != full.key
    assert small.frames_dir.parent == full.frames_dir.parent == root
    manifest = json.loads((small.frames_dir / PLATE_MANIFEST_NAME).read_text())
    assert (manifest["width"], manifest["height"], manifest["footage_size"]) == (48, 32, [384, 256])
    files = sorted(small.frames_dir.glob("frame_*.png"))
    assert len(files) == 8
    bg_small = cv2.resize(bg, (48, 32), interpolation=cv2.INTER_AREA).astype(float)
    for i in range(1, 9):
        img = cv2.imread(str(small.frames_dir / plate_frame_name(i, "png")))
        ref = cv2.imread(str(full.frames_dir / plate_frame_name(i, "png")))
        assert img.shape == (32, 48, 3) and ref.shape == (256, 384, 3)
        ref = cv2.resize(ref, (48, 32), interpolation=cv2.INTER_AREA)
        assert np.abs(img.astype(float) - ref).mean() < 3.0
        err = np.abs(img.astype(float) - bg_small).max(axis=2)
        assert err.max() < 40.0, (i, err.max())  # no trace of the block (150 levels off the background)
    assert small.seen_fraction == pytest.approx(full.seen_fraction, abs=0.02)
    again = PlateSequenceJob(info, small_masks, options=opts, cache_root=root, size=(48, 32)).run()
    assert again.cached and again.frames_dir == small.frames_dir
    with pytest.raises(SolverInputError, match="make the masks at the plate's size"):
        PlateSequenceJob(info, actor_masks(probs, (384, 256)), cache_root=root, size=(48, 32))
    with pytest.raises(SolverInputError, match="footage's size or smaller"):
        PlateSequenceJob(info, actor_masks(probs, (384, 256)), cache_root=root, size=(768, 512))
    with pytest.raises(SolverInputError, match=r"pass footage_size=\(384, 256\)"):
        PlateSequenceJob(info, actor_masks(probs, (48, 32)), cache_root=root, size=(48, 32))


def test_footage_frames_at_the_footage_size_are_the_decoded_files(tmp_path):
    """At the footage's own size nothing is resampled: the plate is what it was before the option."""
    frames, _, _ = big_clip(n=2)
    info = fake_footage(tmp_path, frames)
    raw = cv2.imread(str(info.frame_path(2)), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(FootageFrames(info, (384, 256))[1], raw)
    np.testing.assert_array_equal(FootageFrames(info)[1], raw)
    small = FootageFrames(info, (48, 32))[1]  # 1/2-scale decode (192x128), then INTER_AREA
    diff = np.abs(small.astype(int) - cv2.resize(raw, (48, 32), interpolation=cv2.INTER_AREA))
    assert diff.mean() < 2.0 and diff.max() <= 12  # per-channel pixel noise: the hardest case


def test_the_plate_key_digests_every_plate_module():
    """The plate key's code digest follows its entry module's imports to every file of solvers/plate/."""
    from solvers.io.cache_key import PACKAGE_ROOT, module_closure
    from solvers.plate.sequence import PLATE_CODE_ENTRY

    closure = set(module_closure([PLATE_CODE_ENTRY]))
    modules = {
        p.relative_to(PACKAGE_ROOT).as_posix()
        for p in (PACKAGE_ROOT / "solvers" / "plate").glob("*.py")
        if p.name != "__init__.py"
    }
    assert len(modules) >= 6 and modules <= closure
