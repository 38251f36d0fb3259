"""BlazePose pre/post-processing (pose-models.md section 7) with fake sessions; no model files needed."""

import math

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.source import blazepose as bp


def test_anchors_count_layout_and_order():
    a = bp.generate_anchors()
    assert a.shape == (2254, 2)
    np.testing.assert_allclose(a[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(a[1], a[0])  # 2 anchors per cell on the stride-8 layer
    np.testing.assert_allclose(a[2], [1.5 / 28, 0.5 / 28])  # x varies fastest
    np.testing.assert_allclose(a[1568], [0.5 / 14, 0.5 / 14])  # stride 16 starts after 28*28*2
    np.testing.assert_allclose(a[1568 + 392 : 1568 + 392 + 6], [[0.5 / 7, 0.5 / 7]] * 6)  # 3 merged layers
    np.testing.assert_allclose(a[-1], [6.5 / 7, 6.5 / 7])


def test_letterbox_pads_with_mid_grey_and_maps_back():
    img = np.full((100, 200, 3), 255, dtype=np.uint8)
    tensor, lb = bp.letterbox(img)
    assert tensor.shape == (1, 224, 224, 3) and tensor.dtype == np.float32
    assert lb.pad_x == 0 and lb.pad_y == 56
    assert tensor[0, 0, 0, 0] == 0.0 and tensor[0, 112, 112, 0] == pytest.approx(1.0)
    # the letterbox centre is the image centre; (0, 56)/224 is the image's top-left corner
    np.testing.assert_allclose(lb.to_image([[0.5, 0.5], [0.0, 56 / 224]]), [[100.0, 50.0], [0.0, 0.0]])
    with pytest.raises(SolverInputError, match="uint8 BGR"):
        bp.letterbox(np.zeros((10, 10), dtype=np.uint8))


def _raw_detection(index, centre_px, size_px, kp0_px, kp1_px, logit=4.0):
    """Raw detector outputs encoding one detection at anchor ``index`` (224-pixel letterbox units)."""
    anchors = bp.generate_anchors() * 224
    boxes = np.zeros((1, 2254, 12), dtype=np.float32)
    scores = np.full((1, 2254, 1), -10.0, dtype=np.float32)
    a = anchors[index]
    boxes[0, index, 0:2] = np.asarray(centre_px) - a
    boxes[0, index, 2:4] = size_px
    boxes[0, index, 4:6] = np.asarray(kp0_px) - a
    boxes[0, index, 6:8] = np.asarray(kp1_px) - a
    scores[0, index, 0] = logit
    return boxes, scores


def test_decode_detections_to_image_pixels():
    img = np.zeros((448, 448, 3), dtype=np.uint8)  # letterbox scale 0.5, no padding
    _, lb = bp.letterbox(img)
    boxes, scores = _raw_detection(100, (60.0, 70.0), (20.0, 30.0), (60.0, 80.0), (60.0, 40.0))
    dets = bp.decode_detections(boxes, scores, lb)
    assert len(dets) == 1
    d = dets[0]
    assert d.score == pytest.approx(1 / (1 + math.exp(-4.0)))
    np.testing.assert_allclose(d.box, [100.0, 110.0, 140.0, 170.0], atol=1e-4)
    np.testing.assert_allclose(d.keypoints[:2], [[120.0, 160.0], [120.0, 80.0]], atol=1e-4)
    scores[0, 100, 0] = -0.1  # sigmoid < 0.5
    assert bp.decode_detections(boxes, scores, lb) == []


def test_weighted_nms_merges_overlaps_and_keeps_the_top_score():
    kp = np.zeros((4, 2))
    a = bp.Detection(np.array([0.0, 0.0, 10.0, 10.0]), kp, 0.9)
    b = bp.Detection(np.array([1.0, 1.0, 11.0, 11.0]), kp + 3.0, 0.6)
    far = bp.Detection(np.array([50.0, 50.0, 60.0, 60.0]), kp, 0.7)
    out = bp.weighted_nms([b, far, a])
    assert [d.score for d in out] == [0.9, 0.7]
    np.testing.assert_allclose(out[0].box, (0.9 * a.box + 0.6 * b.box) / 1.5)
    np.testing.assert_allclose(out[0].keypoints, np.full((4, 2), 0.6 * 3.0 / 1.5))
    assert bp.box_iou([0, 0, 10, 10], [20, 20, 30, 30]) == 0.0


@pytest.mark.parametrize(
    ("kp1", "rotation"),
    [
        ((100.0, 60.0), 0.0),
        ((140.0, 100.0), math.pi / 2),
        ((60.0, 100.0), -math.pi / 2),
        ((100.0, 140.0), -math.pi),
    ],
)
def test_roi_from_keypoints_size_and_rotation(kp1, rotation):
    roi = bp.roi_from_keypoints((100.0, 100.0), kp1, 0.8)
    assert (roi.cx, roi.cy, roi.score) == (100.0, 100.0, 0.8)
    assert roi.side == pytest.approx(2 * 40.0 * 1.25)
    assert roi.rotation == pytest.approx(rotation)
    # the kp0 -> kp1 direction points up in the crop
    t_roi_from_image, t_image_from_roi = bp.roi_affines(roi)
    p0, p1 = bp.apply_affine(t_roi_from_image, [(100.0, 100.0), kp1])
    np.testing.assert_allclose(p0, [128.0, 128.0], atol=1e-4)
    np.testing.assert_allclose(p1, [128.0, 128.0 - 256.0 / 2.5], atol=1e-4)
    np.testing.assert_allclose(bp.apply_affine(t_image_from_roi, [p0, p1]), [(100.0, 100.0), kp1], atol=1e-4)


def test_crop_roi_puts_the_scale_point_up():
    """A person lying with the head to the right: a red dot there ends up at the top of the crop."""
    img = np.zeros((200, 200, 3), dtype=np.uint8)
    img[95:106, 145:156] = (0, 0, 255)  # BGR red around (150, 100)
    roi = bp.roi_from_keypoints((100.0, 100.0), (150.0, 100.0))
    crop = bp.crop_roi(img, roi)
    assert crop.tensor.shape == (1, 256, 256, 3) and crop.tensor.dtype == np.float32
    red = crop.tensor[0, :, :, 0]  # RGB: channel 0 is red
    ys, xs = np.nonzero(red > 0.5)
    assert abs(xs.mean() - 128.0) < 2.0 and abs(ys.mean() - (128.0 - 256.0 / 2.5)) < 2.0
    assert crop.tensor.max() <= 1.0


def test_refine_from_heatmap():
    heat = np.full((64, 64, 39), -20.0)
    heat[20, 30, 0] = 20.0  # point 0: confident peak at row 20, col 30
    heat[40, 40, 1] = -0.5  # point 1: max sigmoid 0.38 < 0.5, unchanged
    pts = np.array([[32 * 4.0 + 5, 21 * 4.0], [40 * 4.0, 40 * 4.0], [300.0, 10.0]])
    out = bp.refine_from_heatmap(pts, heat)
    np.testing.assert_allclose(out[0], [30 * 4.0, 20 * 4.0], atol=1e-6)
    np.testing.assert_allclose(out[1:], pts[1:])  # low confidence; outside the map


def _landmark_outputs(points_roi, world_roi, vis_logit=2.0, flag=0.97, mask_logit=None):
    lm = np.zeros((39, 5))
    lm[:, :2] = points_roi
    lm[:, 2] = 10.0
    lm[:, 3] = vis_logit
    lm[:, 4] = -vis_logit
    mask = np.full((1, 256, 256, 1), -20.0 if mask_logit is None else mask_logit, dtype=np.float32)
    heat = np.full((1, 64, 64, 39), -20.0, dtype=np.float32)
    return lm.reshape(1, 195), np.array([[flag]]), mask, heat, np.asarray(world_roi).reshape(1, 117)


def test_decode_landmarks_maps_points_world_and_next_roi():
    roi = bp.Roi(300.0, 200.0, 100.0, math.pi / 2)
    crop = bp.crop_roi(np.zeros((400, 600, 3), dtype=np.uint8), roi)
    pts = np.tile([128.0, 128.0], (39, 1))
    pts[0] = (128.0, 28.0)  # up in the crop = +x in the image for a 90 degree ROI
    pts[33], pts[34] = (128.0, 128.0), (128.0, 128.0 - 40.0)
    world = np.zeros((39, 3))
    world[0] = (1.0, 0.0, 0.5)
    res = bp.decode_landmarks(*_landmark_outputs(pts, world), crop)
    assert res.keypoints.shape == (33, 3) and res.visibility.shape == (33,) and res.world.shape == (33, 3)
    np.testing.assert_allclose(res.keypoints[0, :2], [300.0 + 100.0 * 100 / 256, 200.0], atol=1e-6)
    np.testing.assert_allclose(res.keypoints[1, :2], [300.0, 200.0], atol=1e-6)
    assert res.keypoints[0, 2] == pytest.approx(10.0 * 100.0 / 256.0)
    np.testing.assert_allclose(res.visibility, 1 / (1 + math.exp(-2.0)))
    np.testing.assert_allclose(res.presence, 1 / (1 + math.exp(2.0)))
    assert res.flag == pytest.approx(0.97)
    # world x of the ROI frame turns into image +y (down) for a 90 degree clockwise ROI; z unchanged
    np.testing.assert_allclose(res.world[0], [0.0, 1.0, 0.5], atol=1e-12)
    assert res.next_roi.rotation == pytest.approx(math.pi / 2)
    assert res.next_roi.side == pytest.approx(2 * 1.25 * 40.0 * 100.0 / 256.0)
    assert res.next_roi.score == pytest.approx(0.97)


def test_mask_warps_back_into_the_roi_only():
    roi = bp.Roi(100.0, 100.0, 80.0, 0.3)
    crop = bp.crop_roi(np.zeros((200, 300, 3), dtype=np.uint8), roi)
    res = bp.decode_landmarks(
        *_landmark_outputs(np.full((39, 2), 128.0), np.zeros((39, 3)), mask_logit=20.0), crop
    )
    full = res.mask_image((300, 200))
    assert full.shape == (200, 300) and full.dtype == np.uint8
    assert full[100, 100] == 255 and full[10, 250] == 0
    assert (full > 127).sum() == pytest.approx(80.0 * 80.0, rel=0.05)
    half = res.mask_image((300, 200), 0.5)
    assert half.shape == (100, 150) and half[50, 50] == 255


class FakeSession:
    """Records its input and returns fixed outputs (onnxruntime's run interface)."""

    def __init__(self, outputs):
        self.outputs = outputs
        self.calls = []

    def run(self, output_names, feed):
        self.calls.append((list(output_names), {k: v.shape for k, v in feed.items()}))
        return self.outputs


def test_blazepose_runs_injected_sessions():
    boxes, scores = _raw_detection(400, (112.0, 112.0), (40.0, 40.0), (112.0, 130.0), (112.0, 80.0))
    pts = np.tile([128.0, 128.0], (39, 1))
    pts[34] = (128.0, 60.0)
    landmark = FakeSession(_landmark_outputs(pts, np.zeros((39, 3))))
    model = bp.BlazePose(FakeSession([boxes, scores]), landmark)
    img = np.zeros((224, 224, 3), dtype=np.uint8)
    dets = model.detect(img)
    assert len(dets) == 1
    roi = bp.detection_roi(dets[0])
    np.testing.assert_allclose([roi.cx, roi.cy, roi.side], [112.0, 130.0, 2 * 1.25 * 50.0], atol=1e-4)
    res = model.landmarks(img, roi)
    assert landmark.calls == [(list(bp.LANDMARK_OUTPUTS), {"input_1": (1, 256, 256, 3)})]
    assert model.detector.calls[0] == (list(bp.DETECTOR_OUTPUTS), {"input_1": (1, 224, 224, 3)})
    np.testing.assert_allclose(res.keypoints[:, :2], np.tile([112.0, 130.0], (33, 1)), atol=1e-3)


def test_from_models_rejects_unknown_variants():
    with pytest.raises(SolverInputError, match="available: 'lite', 'full', 'heavy', 'lite_flip'"):
        bp.BlazePose.from_models("medium")


def _refine_loop(pts, heat, kernel=7, min_conf=0.5):
    """MediaPipe's RefineLandmarksFromHeatmap written as its C++ loop, for comparison."""
    out = np.array(pts, dtype=np.float64)
    off = (kernel - 1) // 2
    for i, (x, y) in enumerate(out):
        col, row = int(x / 256 * 64), int(y / 256 * 64)
        if not (0 <= col < 64 and 0 <= row < 64):
            continue
        s = wc = wr = mx = 0.0
        for r in range(max(0, row - off), min(64, row + off + 1)):
            for c in range(max(0, col - off), min(64, col + off + 1)):
                conf = 1 / (1 + math.exp(-heat[r, c, i]))
                s, wc, wr, mx = s + conf, wc + c * conf, wr + r * conf, max(mx, conf)
        if mx >= min_conf and s > 0:
            out[i] = (wc / s / 64 * 256, wr / s / 64 * 256)
    return out


def test_refine_matches_the_reference_loop():
    rng = np.random.default_rng(1)
    heat = rng.normal(-1.0, 2.0, size=(64, 64, 39))
    pts = rng.uniform(-20, 276, size=(33, 2))
    pts[0], pts[1] = (1.0, 1.0), (255.5, 0.2)  # windows clipped at the corners
    np.testing.assert_allclose(bp.refine_from_heatmap(pts, heat), _refine_loop(pts, heat), atol=1e-9)


def _refine_full_map(pts, heatmap_logits, kernel=7, min_confidence=0.5):
    """The refinement as it was before #17: the sigmoid of the whole map, zero-padded, then the windows."""
    pts = np.array(pts, dtype=np.float64).reshape(-1, 2)
    hm = np.asarray(heatmap_logits, dtype=np.float64).reshape(64, 64, -1)
    n, off = pts.shape[0], (kernel - 1) // 2
    col = np.trunc(pts[:, 0] / 256 * 64).astype(np.int64)
    row = np.trunc(pts[:, 1] / 256 * 64).astype(np.int64)
    inside = (col >= 0) & (col < 64) & (row >= 0) & (row < 64)
    conf_map = np.zeros((64 + 2 * off, 64 + 2 * off, n))
    conf_map[off : off + 64, off : off + 64] = bp.sigmoid(hm[:, :, :n])
    k = np.arange(kernel)
    rr = np.clip(row, 0, 63)[:, None] + k
    cc = np.clip(col, 0, 63)[:, None] + k
    win = conf_map[rr[:, :, None], cc[:, None, :], np.arange(n)[:, None, None]]
    total = win.sum(axis=(1, 2))
    ok = inside & (win.max(axis=(1, 2)) >= min_confidence) & (total > 0.0)
    safe = np.where(total > 0.0, total, 1.0)
    pts[ok, 0] = (np.einsum("nij,nj->n", win, cc - off) / safe)[ok] / 64 * 256
    pts[ok, 1] = (np.einsum("nij,ni->n", win, rr - off) / safe)[ok] / 64 * 256
    return pts


def test_refine_windows_only_equals_the_full_map_bit_for_bit():
    """Regression for #17: the sigmoid on the windows only gives exactly the numbers of the whole map's."""
    rng = np.random.default_rng(17)
    for trial in range(200):
        heat = rng.normal(rng.uniform(-6.0, 2.0), 3.0, size=(1, 64, 64, 39)).astype(np.float32)
        pts = rng.uniform(-20, 276, size=(33, 2)) if trial % 2 else rng.uniform(0, 256, size=(33, 2))
        pts[0], pts[1], pts[2] = (0.5, 0.5), (255.9, 255.9), (3.0, 250.0)  # windows clipped at the corners
        np.testing.assert_array_equal(bp.refine_from_heatmap(pts, heat), _refine_full_map(pts, heat))


def test_flip_average_of_an_exact_mirror_gives_the_outputs_back():
    """Known answer: a mirrored run that is the exact mirror image of the first averages to the first."""
    rng = np.random.default_rng(5)
    lm = rng.uniform(0, 256, (1, bp.NUM_POINTS * 5))
    flag = rng.normal(size=(1, 1))
    mask = rng.normal(size=(1, 256, 256, 1))
    heat = rng.normal(size=(1, 64, 64, bp.NUM_POINTS))
    world = rng.normal(size=(1, bp.NUM_POINTS * 3))
    perm = np.asarray(bp.FLIP_PERMUTATION)
    assert np.array_equal(perm[perm], np.arange(bp.NUM_POINTS))  # an involution
    p = lm.reshape(bp.NUM_POINTS, 5)[perm].copy()
    p[:, 0] = bp.LANDMARK_SIZE - p[:, 0]
    w = world.reshape(bp.NUM_POINTS, 3)[perm].copy()
    w[:, 0] *= -1
    mirrored = (p.reshape(1, -1), flag, mask[:, :, ::-1], heat[:, :, ::-1, :][..., perm], w.reshape(1, -1))
    out = bp.average_flipped((lm, flag, mask, heat, world), mirrored)
    for got, want in zip(out, (lm, flag, mask, heat, world), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
    # The left wrist of the mirrored run is the right wrist of the image: its label is swapped back.
    assert bp.FLIP_PERMUTATION[15] == 16 and bp.FLIP_PERMUTATION[0] == 0
