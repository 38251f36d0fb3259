"""The BlazePose ONNX models (``make models``): the DENSIFY decoder, the locator, and ONNX vs LiteRT.

The converter (scripts/tflite2onnx.py) is checked against the original ``.tflite`` run by
``ai-edge-litert`` on the same inputs: a smooth synthetic image (always) and real video frames from
``../shared/data/video`` (when that folder exists), letterboxed to 224 for the detector and cropped to
the detected ROI at 256 for the landmark models (pose-models.md sections 7.1-7.5). Tests skip, with the
reason, when the models, the cached ``.tflite`` sources or ai-edge-litert are absent.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from solvers.errors import ModelFileError
from solvers.source import pose_models

ROOT = Path(__file__).resolve().parents[2]
VIDEO = ROOT.parent / "shared" / "data" / "video"
#: (file under VIDEO, frame indices) used as real inputs when present.
REAL_FRAMES = (("sports2d/demo.mp4", (0, 20, 150)), ("pose2sim_single_person/cam01.mp4", (0, 60)))
LANDMARK_MODELS = ("pose_landmark_lite", "pose_landmark_full", "pose_landmark_heavy")


def _load_script(name: str) -> ModuleType:
    """Import scripts/<name>.py (dev scripts are not a package)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


t2o = _load_script("tflite2onnx")
DM = t2o.DimMetadata


# --------------------------------------------------------------------------------------------------
# (a) DENSIFY decoder, known answers


def _csr(segments: list[int], indices: list[int]) -> Any:
    return DM(array_segments=np.array(segments), array_indices=np.array(indices))


def test_densify_csr_matrix() -> None:
    dense = t2o.densify(
        np.array([1, 2, 3, 4], dtype=np.float32),
        [3, 4],
        [0, 1],
        [],
        [DM(dense_size=3), _csr([0, 2, 2, 4], [0, 3, 1, 2])],
    )
    np.testing.assert_array_equal(dense, [[1, 0, 0, 2], [0, 0, 0, 0], [0, 3, 4, 0]])
    assert dense.dtype == np.float32


def test_densify_block_map_2x2() -> None:
    # 4x4 in 2x2 blocks; block row 0 keeps block column 0, block row 1 keeps block column 1.
    dense = t2o.densify(
        np.arange(1, 9, dtype=np.float16),
        [4, 4],
        [0, 1, 2, 3],
        [0, 1],
        [DM(dense_size=2), _csr([0, 1, 2], [0, 1]), DM(dense_size=2), DM(dense_size=2)],
    )
    want = [[1, 2, 0, 0], [3, 4, 0, 0], [0, 0, 5, 6], [0, 0, 7, 8]]
    np.testing.assert_array_equal(dense, want)
    assert dense.dtype == np.float16


def test_densify_dense_levels_feed_csr_positions() -> None:
    # The detector's layout: [O, 1, 1, I], dense O, 1, 1 then CSR over I (position = flattened index).
    dense = t2o.densify(
        np.array([7, 8, 9], dtype=np.float32),
        [2, 1, 1, 3],
        [0, 1, 2, 3],
        [],
        [DM(dense_size=2), DM(dense_size=1), DM(dense_size=1), _csr([0, 2, 3], [0, 2, 1])],
    )
    want = np.zeros((2, 1, 1, 3), dtype=np.float32)
    want[0, 0, 0, 0], want[0, 0, 0, 2], want[1, 0, 0, 1] = 7, 8, 9
    np.testing.assert_array_equal(dense, want)


def test_densify_column_major_traversal() -> None:
    # traversal_order [1, 0]: columns outer (dense 3), rows inner (CSR).
    dense = t2o.densify(
        np.array([1, 3, 2], dtype=np.float32),
        [2, 3],
        [1, 0],
        [],
        [DM(dense_size=3), _csr([0, 1, 2, 3], [0, 1, 0])],
    )
    np.testing.assert_array_equal(dense, [[1, 0, 2], [0, 3, 0]])


def _encode_block_csr(dense: np.ndarray, block: tuple[int, int]) -> tuple[np.ndarray, list[Any]]:
    """Independent reference encoder: 2-D dense -> (values, dim metadata) with CSR over block columns."""
    br, bc = block
    rows, cols = dense.shape[0] // br, dense.shape[1] // bc
    segments, indices, values = [0], [], []
    for r in range(rows):
        for c in range(cols):
            blk = dense[r * br : (r + 1) * br, c * bc : (c + 1) * bc]
            if np.any(blk):
                indices.append(c)
                values.extend(blk.reshape(-1))
        segments.append(len(indices))
    meta = [DM(dense_size=rows), _csr(segments, indices), DM(dense_size=br), DM(dense_size=bc)]
    return np.asarray(values, dtype=dense.dtype), meta


def test_densify_round_trip_random_blocks() -> None:
    rng = np.random.default_rng(3)
    dense = rng.normal(size=(8, 12)).astype(np.float32)
    keep = rng.random((4, 4)) < 0.4
    dense *= np.kron(keep, np.ones((2, 3))).astype(np.float32)
    values, meta = _encode_block_csr(dense, (2, 3))
    got = t2o.densify(values, [8, 12], [0, 1, 2, 3], [0, 1], meta)
    np.testing.assert_array_equal(got, dense)


def test_densify_rejects_wrong_value_count() -> None:
    with pytest.raises(t2o.ConversionError, match="stored values"):
        t2o.densify(np.zeros(3), [3, 4], [0, 1], [], [DM(dense_size=3), _csr([0, 2, 2, 4], [0, 3, 1, 2])])


# --------------------------------------------------------------------------------------------------
# Locator


def test_model_path_unknown_name() -> None:
    with pytest.raises(ModelFileError, match="available: pose_detection"):
        pose_models.model_path("pose_landmark_huge")


def test_model_path_missing_says_make_models(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("DOASIDO_MODELS", str(tmp_path / "env"))
    monkeypatch.setattr(pose_models, "package_data_dir", lambda: tmp_path / "pkg")
    monkeypatch.setattr(pose_models, "cache_dir", lambda: tmp_path / "cache")
    with pytest.raises(ModelFileError, match="run 'make models'"):
        pose_models.model_path("pose_detection")
    with pytest.raises(ModelFileError, match="run 'make models'"):
        pose_models.load_session("pose_landmark_full")


def test_model_path_search_order(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for sub in ("env", "pkg/models", "cache/models"):
        (tmp_path / sub).mkdir(parents=True)
        (tmp_path / sub / "pose_detection.onnx").write_bytes(b"x")
    monkeypatch.setattr(pose_models, "package_data_dir", lambda: tmp_path / "pkg")
    monkeypatch.setattr(pose_models, "cache_dir", lambda: tmp_path / "cache")
    monkeypatch.delenv("DOASIDO_MODELS", raising=False)
    assert pose_models.model_path("pose_detection") == tmp_path / "pkg/models/pose_detection.onnx"
    monkeypatch.setenv("DOASIDO_MODELS", str(tmp_path / "env"))
    assert pose_models.model_path("pose_detection") == tmp_path / "env/pose_detection.onnx"
    (tmp_path / "env/pose_detection.onnx").unlink()
    (tmp_path / "pkg/models/pose_detection.onnx").unlink()
    assert pose_models.model_path("pose_detection") == tmp_path / "cache/models/pose_detection.onnx"


def test_session_options_one_thread_no_spinning_all_optimisations() -> None:
    """Regression for #17: spin-waiting worker threads about doubled the pass on 2 shared cores."""
    ort = pytest.importorskip("onnxruntime")
    opts = pose_models.session_options()
    assert opts.intra_op_num_threads == pose_models.DEFAULT_THREADS == 1
    assert opts.inter_op_num_threads == 1
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert opts.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert opts.get_session_config_entry("session.inter_op.allow_spinning") == "0"
    assert pose_models.session_options(3).intra_op_num_threads == 3
    with pytest.raises(ModelFileError, match="threads must be >= 1"):
        pose_models.session_options(0)


# --------------------------------------------------------------------------------------------------
# (b) ONNX vs LiteRT


@cache
def _session(name: str) -> Any:
    try:
        return pose_models.load_session(name, threads=2)
    except ModelFileError as err:
        pytest.skip(f"{name}: {err}")


@cache
def _interpreter(name: str) -> Any:
    if importlib.util.find_spec("ai_edge_litert") is None:
        pytest.skip("ai-edge-litert is not installed: run 'make venv'")
    data = _load_script("fetch_models").cached_source(name)
    if data is None:
        pytest.skip(f"{name}.tflite: its package is not in the download cache: run 'make models'")
    from ai_edge_litert.interpreter import Interpreter

    it = Interpreter(model_content=data, num_threads=2)
    it.allocate_tensors()
    return it


def _both(name: str, x: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(ONNX outputs, LiteRT outputs) on the same NHWC float32 input, both in TFLite output order."""
    sess = _session(name)
    it = _interpreter(name)
    it.set_tensor(it.get_input_details()[0]["index"], x)
    it.invoke()
    ref = [it.get_tensor(d["index"]).copy() for d in it.get_output_details()]
    got = sess.run(None, {pose_models.INPUT_NAME: x})
    return got, ref


def _smooth_image(seed: int, size: int) -> np.ndarray:
    """(size, size, 3) float32 RGB in [0, 1]: smooth random colour blobs."""
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(seed)
    small = rng.random((9, 9, 3)).astype(np.float32)
    return np.clip(cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


@cache
def _frames() -> tuple[tuple[str, np.ndarray], ...]:
    """Real RGB uint8 frames (label, (H, W, 3)) from ../shared/data/video; empty when absent."""
    if not VIDEO.is_dir():
        return ()
    cv2 = pytest.importorskip("cv2")
    out = []
    for rel, indices in REAL_FRAMES:
        path = VIDEO / rel
        if not path.is_file():
            continue
        cap = cv2.VideoCapture(str(path))
        try:
            for i in indices:
                cap.set(cv2.CAP_PROP_POS_FRAMES, i)
                ok, bgr = cap.read()
                if ok:
                    out.append((f"{rel}#{i}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        finally:
            cap.release()
    return tuple(out)


def _letterbox(rgb: np.ndarray) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Section 7.1: (1, 224, 224, 3) in [-1, 1], the scale and the (x, y) padding in 224-pixel units."""
    cv2 = pytest.importorskip("cv2")
    h, w = rgb.shape[:2]
    s = 224.0 / max(h, w)
    nw, nh = round(w * s), round(h * s)
    img = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA).astype(np.float32) / 127.5 - 1.0
    canvas = np.zeros((224, 224, 3), dtype=np.float32)
    px, py = (224 - nw) // 2, (224 - nh) // 2
    canvas[py : py + nh, px : px + nw] = img
    return canvas[None], s, (float(px), float(py))


def _anchors() -> np.ndarray:
    """Section 7.2: (2254, 2) anchor centres, normalised."""
    centres = []
    for stride, per_cell in ((8, 2), (16, 2), (32, 6)):
        fm = math.ceil(224 / stride)
        ys, xs = np.meshgrid(np.arange(fm), np.arange(fm), indexing="ij")
        c = np.stack([(xs + 0.5) / fm, (ys + 0.5) / fm], axis=-1).reshape(-1, 2)
        centres.append(np.repeat(c, per_cell, axis=0))
    return np.concatenate(centres)


def _best_detection(boxes: np.ndarray, scores: np.ndarray) -> tuple[float, np.ndarray]:
    """(score, (4, 2) keypoints in 224-pixel units) of the top-scoring anchor (section 7.3)."""
    anchors = _anchors()
    i = int(np.argmax(scores[0, :, 0]))
    score = 1.0 / (1.0 + math.exp(-float(scores[0, i, 0])))
    kps = boxes[0, i, 4:12].reshape(4, 2) / 224.0 + anchors[i]
    return score, kps * 224.0


def _roi_crop(rgb: np.ndarray, kps224: np.ndarray, s: float, pad: tuple[float, float]) -> np.ndarray:
    """Section 7.5: (1, 256, 256, 3) in [0, 1], the rotated square ROI from keypoints 0 and 1."""
    cv2 = pytest.importorskip("cv2")
    kp = (kps224 - np.array(pad)) / s  # image pixels
    (x0, y0), (x1, y1) = kp[0], kp[1]
    side = 2.0 * math.hypot(x1 - x0, y1 - y0) * 1.25
    theta = math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0)
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5]]) * side
    src = (corners @ rot.T + kp[0]).astype(np.float32)
    dst = np.array([[0, 0], [256, 0], [0, 256]], dtype=np.float32)
    warp = cv2.getAffineTransform(src, dst)
    crop = cv2.warpAffine(rgb, warp, (256, 256), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return (crop.astype(np.float32) / 255.0)[None]


def _detector_inputs() -> list[tuple[str, np.ndarray]]:
    inputs = [("synthetic", (_smooth_image(1, 224) * 2.0 - 1.0)[None])]
    inputs += [(label, _letterbox(rgb)[0]) for label, rgb in _frames()]
    return inputs


def _landmark_inputs() -> list[tuple[str, np.ndarray]]:
    inputs = [("synthetic", _smooth_image(2, 256)[None])]
    det = _session("pose_detection")
    for label, rgb in _frames():
        x, s, pad = _letterbox(rgb)
        boxes, scores = det.run(None, {pose_models.INPUT_NAME: x})
        _, kps = _best_detection(boxes, scores)
        inputs.append((label, _roi_crop(rgb, kps, s, pad)))
    return inputs


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60.0, 60.0)))


def test_detector_io_names_and_shapes() -> None:
    sess = _session("pose_detection")
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [("input_1", [1, 224, 224, 3])]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [
        ("boxes", [1, 2254, 12]),
        ("scores", [1, 2254, 1]),
    ]


@pytest.mark.parametrize("name", LANDMARK_MODELS)
def test_landmark_io_names_and_shapes(name: str) -> None:
    sess = _session(name)
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [("input_1", [1, 256, 256, 3])]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [
        ("landmarks", [1, 195]),
        ("flag", [1, 1]),
        ("mask", [1, 256, 256, 1]),
        ("heatmap", [1, 64, 64, 39]),
        ("world", [1, 117]),
    ]


# Tolerances. LiteRT differs from itself by as much (its XNNPACK delegate vs its builtin kernels,
# same inputs: detector boxes 2.3e-3, heavy landmark z 1.9e-2): float32 summation order, not conversion.
DETECTOR_TOL = {"boxes": 5e-3, "scores": 1e-3}  # 224-pixel units (values up to ~200); logits
LANDMARK_TOL = {
    "xy": 0.01,  # ROI pixels (0-256)
    "z": 0.02,  # ROI units
    "logits": 2e-3,  # visibility, presence
    "flag": 1e-3,  # [0, 1]
    "world": 1e-4,  # metres
    "mask_sigmoid": 5e-3,  # after sigmoid, [0, 1]
    "mask_rel": 5e-3,  # logits, relative to the largest |logit| (~1000 on a person)
    "heatmap": 3e-3,  # logits
}


def test_detector_matches_litert() -> None:
    for label, x in _detector_inputs():
        (boxes, scores), (ref_boxes, ref_scores) = _both("pose_detection", x)
        assert np.abs(boxes - ref_boxes).max() <= DETECTOR_TOL["boxes"], label
        assert np.abs(scores - ref_scores).max() <= DETECTOR_TOL["scores"], label


@pytest.mark.parametrize("name", LANDMARK_MODELS)
def test_landmarks_match_litert(name: str) -> None:
    for label, x in _landmark_inputs():
        got, ref = _both(name, x)
        lm, flag, mask, heat, world = got
        r_lm, r_flag, r_mask, r_heat, r_world = ref
        what = f"{name} on {label}"
        tol = LANDMARK_TOL
        d = np.abs(lm - r_lm).reshape(39, 5).max(axis=0)
        assert d[:2].max() <= tol["xy"] and d[2] <= tol["z"] and d[3:].max() <= tol["logits"], (what, d)
        assert np.abs(flag - r_flag).max() <= tol["flag"], what
        assert np.abs(world - r_world).max() <= tol["world"], what
        assert np.abs(_sigmoid(mask) - _sigmoid(r_mask)).max() <= tol["mask_sigmoid"], what
        assert np.abs(mask - r_mask).max() <= tol["mask_rel"] * max(1.0, float(np.abs(r_mask).max())), what
        assert np.abs(heat - r_heat).max() <= tol["heatmap"], what


def test_detector_finds_person_on_pose2sim_cam01() -> None:
    frames = dict(_frames())
    rgb = frames.get("pose2sim_single_person/cam01.mp4#0")
    if rgb is None:
        pytest.skip(f"{VIDEO / 'pose2sim_single_person/cam01.mp4'} is absent")
    x, s, pad = _letterbox(rgb)
    boxes, scores = _session("pose_detection").run(None, {pose_models.INPUT_NAME: x})
    score, kps = _best_detection(boxes, scores)
    assert score > 0.5
    hip = (kps[0] - np.array(pad)) / s
    h, w = rgb.shape[:2]
    assert 0 <= hip[0] < w and 0 <= hip[1] < h, hip
    # The person is there: the landmark model on the ROI agrees (presence flag).
    flag = _session("pose_landmark_full").run(None, {pose_models.INPUT_NAME: _roi_crop(rgb, kps, s, pad)})[1]
    assert float(flag[0, 0]) > 0.5


def test_conversion_is_deterministic() -> None:
    pytest.importorskip("onnx")
    pytest.importorskip("tflite")
    data = _load_script("fetch_models").cached_source("pose_detection")
    if data is None:
        pytest.skip("pose_detection.tflite: its package is not in the download cache: run 'make models'")
    assert t2o.convert_bytes(data) == t2o.convert_bytes(data)
