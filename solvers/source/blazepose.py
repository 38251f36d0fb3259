"""BlazePose (MediaPipe GHUM) pre- and post-processing in numpy + cv2.

No bpy. Follows the pipeline facts of ``pose-models.md`` section 7: the SSD person detector on a 224x224
letterbox, the region of interest (ROI) built from detector keypoints 0/1 or from landmarks 33/34, the
256x256 landmark model on an affine crop, heatmap refinement, world landmarks and the segmentation mask.

Frames and units:
    * Image: pixels, origin at the top-left corner of the top-left pixel, x right, y down. Input images
      are (H, W, 3) uint8 **BGR** (OpenCV order); the models get RGB.
    * ROI: a square of ``side`` pixels centred at ``(cx, cy)`` and rotated by ``rotation`` radians
      (clockwise on screen, since y points down). The crop's "up" is the direction from the hip centre
      to the body-scale point. ``T_roi_from_image`` / ``T_image_from_roi`` are (2, 3) affine matrices
      acting on ``(x, y, 1)`` columns; ROI pixels span 0-256.
    * World landmarks: metres, origin at the hip centre, rotated back from the ROI frame by the ROI
      rotation so that they follow the image axes: x right, y down, z forward (away from the camera;
      negative z is towards the camera). Right-handed, camera-like. Convert explicitly before use in
      SMPL (Y up) or Blender (Z up) frames.

Inference goes through injected "session" objects with onnxruntime's interface
(``session.run(output_names, {input_name: array})``); :meth:`BlazePose.from_models` builds them via
``solvers.source.pose_models.load_session`` (onnxruntime is imported lazily there, never here).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import Float32Array, FloatArray, UInt8Array
from ..errors import SolverInputError

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
HEATMAP_SIZE = 64
NUM_ANCHORS = 2254
NUM_LANDMARKS = 33
NUM_POINTS = 39  # 33 landmarks + 2 ROI points (33 hip centre, 34 scale point) + 4 auxiliary
ROI_SCALE = 1.25
SCORE_THRESHOLD = 0.5
NMS_IOU = 0.3
REFINE_KERNEL = 7
REFINE_MIN_CONFIDENCE = 0.5

DETECTOR_OUTPUTS = ("boxes", "scores")
LANDMARK_OUTPUTS = ("landmarks", "flag", "mask", "heatmap", "world")
INPUT_NAME = "input_1"

LANDMARK_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
)  # fmt: skip


class Session(Protocol):
    """The slice of ``onnxruntime.InferenceSession`` this module uses."""

    def run(self, output_names: Sequence[str] | None, input_feed: Mapping[str, Any]) -> Sequence[Any]:
        """Run the model and return the outputs in ``output_names`` order."""
        ...


def sigmoid(x: npt.ArrayLike) -> FloatArray:
    """Numerically safe logistic function, logits clipped to [-100, 100] as MediaPipe does."""
    return np.asarray(1.0 / (1.0 + np.exp(-np.clip(np.asarray(x, dtype=np.float64), -100.0, 100.0))))


# ---------------------------------------------------------------------------------------------------
# Detector


def generate_anchors() -> FloatArray:
    """The detector's 2254 fixed-size SSD anchor centres (``pose-models.md`` 7.2).

    Returns:
        (2254, 2) float64 anchor centres (x, y), normalised to the 224x224 letterbox (0-1).
    """
    strides = [8, 16, 32, 32, 32]
    centres: list[FloatArray] = []
    layer = 0
    while layer < len(strides):
        # Layers that share a stride are merged: 2 anchors (scale, interpolated scale) per layer.
        last = layer
        while last < len(strides) and strides[last] == strides[layer]:
            last += 1
        per_cell = 2 * (last - layer)
        fm = math.ceil(DETECTOR_SIZE / strides[layer])
        ys, xs = np.meshgrid(np.arange(fm), np.arange(fm), indexing="ij")
        cell = np.stack([(xs + 0.5) / fm, (ys + 0.5) / fm], axis=-1).reshape(-1, 1, 2)
        centres.append(np.repeat(cell, per_cell, axis=1).reshape(-1, 2))
        layer = last
    anchors = np.concatenate(centres, axis=0).astype(np.float64)
    if anchors.shape[0] != NUM_ANCHORS:  # pragma: no cover - a constant of the model
        raise SolverInputError(f"anchor generation gave {anchors.shape[0]} anchors, expected {NUM_ANCHORS}")
    return anchors


_ANCHORS = generate_anchors()


@dataclass(frozen=True)
class Letterbox:
    """How an image was scaled and padded into the square detector input.

    Attributes:
        scale: letterbox pixels per image pixel.
        pad_x: left padding, letterbox pixels.
        pad_y: top padding, letterbox pixels.
        image_size: (width, height) of the original image, pixels.
    """

    scale: float
    pad_x: float
    pad_y: float
    image_size: tuple[int, int]

    def to_image(self, points_norm: npt.ArrayLike) -> FloatArray:
        """Map (..., 2) points normalised to the letterbox (0-1) to image pixels."""
        p = np.asarray(points_norm, dtype=np.float64) * DETECTOR_SIZE
        return np.asarray((p - np.array([self.pad_x, self.pad_y])) / self.scale)


def check_image(image_bgr: npt.ArrayLike) -> UInt8Array:
    """Validate an (H, W, 3) uint8 BGR frame and return it as a contiguous array."""
    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise SolverInputError(
            f"frames must be (H, W, 3) uint8 BGR arrays (as cv2.VideoCapture.read gives), got "
            f"shape {img.shape} dtype {img.dtype}"
        )
    return np.ascontiguousarray(img)


def downscale(image: UInt8Array, size: tuple[int, int]) -> UInt8Array:
    """Resize an image down to ``size`` = (width, height), fast and with little aliasing.

    An integer-factor box filter (OpenCV's fast INTER_AREA path, on the image cropped by fewer than
    ``factor`` pixels at the right and bottom) followed by bilinear resampling, much cheaper than a
    plain non-integer INTER_AREA on a large frame.

    Args:
        image: (H, W, C) or (H, W) uint8.
        size: (width, height) of the result, pixels, at most the input size.

    Returns:
        The resized image.
    """
    h, w = image.shape[:2]
    nw, nh = size
    k = int(min(w / nw, h / nh))
    if k >= 2:
        boxed = cv2.resize(image[: h // k * k, : w // k * k], (w // k, h // k), interpolation=cv2.INTER_AREA)
        image = np.asarray(boxed, dtype=np.uint8)
    return np.asarray(cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR), dtype=np.uint8)


def letterbox(image_bgr: npt.ArrayLike) -> tuple[Float32Array, Letterbox]:
    """Scale the long side to 224, centre, pad with mid-grey (0 after scaling) and scale to [-1, 1].

    Args:
        image_bgr: (H, W, 3) uint8 BGR image.

    Returns:
        ((1, 224, 224, 3) float32 RGB tensor in [-1, 1], the letterbox transform).
    """
    img = check_image(image_bgr)
    h, w = img.shape[:2]
    scale = DETECTOR_SIZE / max(h, w)
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    small = cv2.cvtColor(downscale(img, (nw, nh)), cv2.COLOR_BGR2RGB)
    tensor = np.zeros((1, DETECTOR_SIZE, DETECTOR_SIZE, 3), dtype=np.float32)
    px, py = (DETECTOR_SIZE - nw) // 2, (DETECTOR_SIZE - nh) // 2
    tensor[0, py : py + nh, px : px + nw] = small.astype(np.float32) / 127.5 - 1.0
    # The exact scale per axis after rounding, so boxes map back without a sub-pixel drift.
    return tensor, Letterbox(nw / w, float(px), float(py), (w, h))


@dataclass(frozen=True)
class Detection:
    """One person detection in image pixels.

    Attributes:
        box: (4,) float64 (xmin, ymin, xmax, ymax), image pixels.
        keypoints: (4, 2) float64 image pixels: 0 hip centre, 1 body-scale point, 2/3 unused.
        score: detection confidence in [0, 1].
    """

    box: FloatArray
    keypoints: FloatArray
    score: float


def decode_detections(
    raw_boxes: npt.ArrayLike,
    raw_scores: npt.ArrayLike,
    lb: Letterbox,
    *,
    threshold: float = SCORE_THRESHOLD,
) -> list[Detection]:
    """Decode the detector's raw outputs (before NMS) to image-pixel detections.

    Args:
        raw_boxes: (1, 2254, 12) or (2254, 12) float, ``cx, cy, w, h`` then 4 keypoints (x, y), in
            224-pixel units relative to the anchor centre.
        raw_scores: (1, 2254, 1) or (2254,) float score logits.
        lb: the letterbox the input was made with.
        threshold: minimum sigmoid score.

    Returns:
        Detections above the threshold, highest score first.
    """
    boxes = np.asarray(raw_boxes, dtype=np.float64).reshape(-1, 12)
    scores = sigmoid(np.asarray(raw_scores).reshape(-1))
    if boxes.shape[0] != NUM_ANCHORS or scores.shape[0] != NUM_ANCHORS:
        raise SolverInputError(
            f"detector outputs must have {NUM_ANCHORS} anchors, got boxes {boxes.shape} scores {scores.shape}"
        )
    keep = np.flatnonzero(scores >= threshold)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    out: list[Detection] = []
    for i in keep:
        raw = boxes[i] / DETECTOR_SIZE
        c = raw[0:2] + _ANCHORS[i]
        half = raw[2:4] / 2.0
        kps = raw[4:12].reshape(4, 2) + _ANCHORS[i]
        corners = lb.to_image(np.stack([c - half, c + half]))
        out.append(Detection(corners.reshape(4), lb.to_image(kps), float(scores[i])))
    return out


def box_iou(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Intersection over union of two (xmin, ymin, xmax, ymax) boxes (0 when either is empty)."""
    a4 = np.asarray(a, dtype=np.float64)
    b4 = np.asarray(b, dtype=np.float64)
    iw = min(a4[2], b4[2]) - max(a4[0], b4[0])
    ih = min(a4[3], b4[3]) - max(a4[1], b4[1])
    if iw <= 0.0 or ih <= 0.0:
        return 0.0
    inter = iw * ih
    union = (a4[2] - a4[0]) * (a4[3] - a4[1]) + (b4[2] - b4[0]) * (b4[3] - b4[1]) - inter
    return float(inter / union) if union > 0.0 else 0.0


def weighted_nms(detections: Sequence[Detection], iou_threshold: float = NMS_IOU) -> list[Detection]:
    """MediaPipe's weighted non-maximum suppression (``pose-models.md`` 7.4).

    Args:
        detections: candidates in any order.
        iou_threshold: candidates overlapping the current best by more than this are merged into it.

    Returns:
        Merged detections, highest score first: the score-weighted mean box and keypoints of each
        group, with the group's top score.
    """
    remaining = sorted(detections, key=lambda d: -d.score)
    out: list[Detection] = []
    while remaining:
        top = remaining[0]
        group = [d for d in remaining if box_iou(top.box, d.box) > iou_threshold or d is top]
        remaining = [d for d in remaining if all(d is not g for g in group)]
        w = np.array([d.score for d in group])
        box = np.einsum("g,gk->k", w, np.stack([d.box for d in group])) / w.sum()
        kps = np.einsum("g,gkc->kc", w, np.stack([d.keypoints for d in group])) / w.sum()
        out.append(Detection(box, kps, top.score))
    return out


# ---------------------------------------------------------------------------------------------------
# ROI


@dataclass(frozen=True)
class Roi:
    """A rotated square region of interest.

    Attributes:
        cx: centre x, image pixels.
        cy: centre y, image pixels.
        side: side length, image pixels.
        rotation: radians in [-pi, pi), clockwise on screen; 0 for an upright person.
        score: confidence of whatever produced the ROI (detector score or presence flag), [0, 1].
    """

    cx: float
    cy: float
    side: float
    rotation: float
    score: float = 1.0

    def as_array(self) -> FloatArray:
        """(5,) float64 ``(cx, cy, side, rotation, score)``."""
        return np.array([self.cx, self.cy, self.side, self.rotation, self.score], dtype=np.float64)

    @staticmethod
    def from_array(values: npt.ArrayLike) -> Roi:
        """Inverse of :meth:`as_array`."""
        v = np.asarray(values, dtype=np.float64).reshape(5)
        return Roi(float(v[0]), float(v[1]), float(v[2]), float(v[3]), float(v[4]))

    def corners(self) -> FloatArray:
        """(4, 2) float64 image pixels of the crop's top-left, top-right, bottom-right, bottom-left."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        u = np.array([c, s]) * self.side  # crop +x in the image
        v = np.array([-s, c]) * self.side  # crop +y in the image
        tl = np.array([self.cx, self.cy]) - (u + v) / 2.0
        return np.stack([tl, tl + u, tl + u + v, tl + v])

    def bounding_box(self) -> FloatArray:
        """(4,) float64 axis-aligned (xmin, ymin, xmax, ymax) of the rotated square, image pixels."""
        p = self.corners()
        return np.concatenate([p.min(axis=0), p.max(axis=0)])


def wrap_angle(angle: float) -> float:
    """Wrap radians to [-pi, pi)."""
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


def roi_from_keypoints(kp0: npt.ArrayLike, kp1: npt.ArrayLike, score: float = 1.0) -> Roi:
    """ROI from the hip centre and the body-scale point (``pose-models.md`` 7.5).

    Args:
        kp0: (2,) hip centre, image pixels.
        kp1: (2,) body-scale point, image pixels.
        score: stored on the ROI.

    Returns:
        centre kp0, side ``2 * |kp1 - kp0| * 1.25``, rotation putting kp0 -> kp1 up in the crop.
    """
    p0 = np.asarray(kp0, dtype=np.float64)
    p1 = np.asarray(kp1, dtype=np.float64)
    d = p1 - p0
    rotation = wrap_angle(math.pi / 2.0 - math.atan2(-d[1], d[0]))
    side = 2.0 * float(np.hypot(d[0], d[1])) * ROI_SCALE
    return Roi(float(p0[0]), float(p0[1]), side, rotation, float(score))


def roi_affines(roi: Roi, size: int = LANDMARK_SIZE) -> tuple[FloatArray, FloatArray]:
    """The affine maps between image pixels and ROI crop pixels.

    Args:
        roi: the region.
        size: crop side, pixels.

    Returns:
        (T_roi_from_image, T_image_from_roi), each (2, 3) float64 acting on (x, y, 1) columns.
    """
    if not roi.side > 0.0:
        raise SolverInputError(f"ROI side must be positive, got {roi.side}")
    corners = roi.corners()
    src = np.array([corners[0], corners[1], corners[3]], dtype=np.float32)
    dst = np.array([[0, 0], [size, 0], [0, size]], dtype=np.float32)
    t_roi_from_image = np.asarray(cv2.getAffineTransform(src, dst), dtype=np.float64)
    t_image_from_roi = np.asarray(cv2.invertAffineTransform(t_roi_from_image), dtype=np.float64)
    return t_roi_from_image, t_image_from_roi


def apply_affine(affine: npt.ArrayLike, points: npt.ArrayLike) -> FloatArray:
    """Apply a (2, 3) affine to (..., 2) points."""
    a = np.asarray(affine, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return np.asarray(p @ a[:, :2].T + a[:, 2])


@dataclass(frozen=True)
class RoiCrop:
    """The landmark model's input for one ROI.

    Attributes:
        tensor: (1, 256, 256, 3) float32 RGB in [0, 1].
        roi: the region it was cut from.
        T_roi_from_image: (2, 3) float64 affine, image pixels -> ROI pixels.
        T_image_from_roi: (2, 3) float64 affine, ROI pixels -> image pixels.
    """

    tensor: Float32Array
    roi: Roi
    T_roi_from_image: FloatArray
    T_image_from_roi: FloatArray


def crop_roi(image_bgr: npt.ArrayLike, roi: Roi) -> RoiCrop:
    """Cut the ROI out of the image with an affine warp to 256x256 (outside the image is black).

    Args:
        image_bgr: (H, W, 3) uint8 BGR image.
        roi: the region.

    Returns:
        The crop and both affines.
    """
    img = check_image(image_bgr)
    t_roi_from_image, t_image_from_roi = roi_affines(roi)
    patch = cv2.warpAffine(
        img,
        t_roi_from_image,
        (LANDMARK_SIZE, LANDMARK_SIZE),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
    rgb = cv2.cvtColor(patch, cv2.COLOR_BGR2RGB).astype(np.float32) * np.float32(1.0 / 255.0)
    return RoiCrop(rgb[None], roi, t_roi_from_image, t_image_from_roi)


# ---------------------------------------------------------------------------------------------------
# Landmarks


def refine_from_heatmap(
    points_roi: npt.ArrayLike,
    heatmap_logits: npt.ArrayLike,
    *,
    kernel: int = REFINE_KERNEL,
    min_confidence: float = REFINE_MIN_CONFIDENCE,
) -> FloatArray:
    """MediaPipe's RefineLandmarksFromHeatmap (``pose-models.md`` 7.7).

    Args:
        points_roi: (N, 2) float landmark (x, y) in ROI pixels (0-256).
        heatmap_logits: (64, 64, C) float heatmap logits, C >= N, one channel per point.
        kernel: odd window size, heatmap cells.
        min_confidence: refine only where the window's maximum sigmoid confidence reaches this.

    Returns:
        (N, 2) float64 refined points, ROI pixels.
    """
    pts = np.array(points_roi, dtype=np.float64).reshape(-1, 2)
    hm = np.asarray(heatmap_logits, dtype=np.float64)
    hm = hm.reshape(hm.shape[-3], hm.shape[-2], hm.shape[-1])
    rows, cols = hm.shape[:2]
    n = pts.shape[0]
    off = (kernel - 1) // 2
    col = np.trunc(pts[:, 0] / LANDMARK_SIZE * cols).astype(np.int64)  # C++ static_cast<int>
    row = np.trunc(pts[:, 1] / LANDMARK_SIZE * rows).astype(np.int64)
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    # Windows clipped to the map == windows on a map padded with zero confidence. Only the n windows'
    # logits go through the sigmoid (n * kernel^2 values, not the whole map).
    k = np.arange(kernel)
    rr = np.clip(row, 0, rows - 1)[:, None] + k  # (n, kernel) rows in the padded map
    cc = np.clip(col, 0, cols - 1)[:, None] + k
    r_map, c_map = rr - off, cc - off  # the same in the map; outside it where < 0 or >= rows / cols
    r_ok, c_ok = (r_map >= 0) & (r_map < rows), (c_map >= 0) & (c_map < cols)
    logits = hm[
        np.clip(r_map, 0, rows - 1)[:, :, None],
        np.clip(c_map, 0, cols - 1)[:, None, :],
        np.arange(n)[:, None, None],
    ]  # (n, kernel, kernel)
    win = np.where(r_ok[:, :, None] & c_ok[:, None, :], sigmoid(logits), 0.0)
    total = win.sum(axis=(1, 2))
    ok = inside & (win.max(axis=(1, 2)) >= min_confidence) & (total > 0.0)
    safe = np.where(total > 0.0, total, 1.0)
    mean_row = np.einsum("nij,ni->n", win, rr - off) / safe
    mean_col = np.einsum("nij,nj->n", win, cc - off) / safe
    pts[ok, 0] = mean_col[ok] / cols * LANDMARK_SIZE
    pts[ok, 1] = mean_row[ok] / rows * LANDMARK_SIZE
    return pts


@dataclass(frozen=True)
class LandmarkResult:
    """Decoded landmark-model outputs for one ROI.

    Attributes:
        keypoints: (33, 3) float64 image pixels (x, y) and relative depth z (ROI units scaled to image
            pixels; smaller is nearer the camera).
        visibility: (33,) float64 in [0, 1].
        presence: (33,) float64 in [0, 1], per-landmark presence.
        flag: person-presence flag of the whole crop, [0, 1].
        world: (33, 3) float64 metres, hip-centred, x right, y down, z forward (module docstring).
        next_roi: ROI for the next frame from points 33/34 (``pose-models.md`` 7.9), score = flag.
        roi: the ROI these landmarks were computed in.
        mask_roi: (256, 256) float32 person probability in the ROI crop.
        T_image_from_roi: (2, 3) float64 affine, ROI pixels -> image pixels.
    """

    keypoints: FloatArray
    visibility: FloatArray
    presence: FloatArray
    flag: float
    world: FloatArray
    next_roi: Roi
    roi: Roi
    mask_roi: Float32Array = field(repr=False)
    T_image_from_roi: FloatArray = field(repr=False)

    def box(self, min_visibility: float = 0.0) -> FloatArray:
        """(4,) float64 (xmin, ymin, xmax, ymax) image pixels around the landmarks with enough visibility.

        Falls back to all 33 landmarks when fewer than 4 pass the threshold.
        """
        sel = self.visibility >= min_visibility
        pts = self.keypoints[sel, :2] if int(sel.sum()) >= 4 else self.keypoints[:, :2]
        return np.concatenate([pts.min(axis=0), pts.max(axis=0)])

    def mask_image(self, image_size: tuple[int, int], scale: float = 1.0) -> UInt8Array:
        """The mask warped back to the image (optionally at a reduced resolution).

        Args:
            image_size: (width, height) of the full image, pixels.
            scale: output pixels per image pixel (e.g. 0.25).

        Returns:
            (round(height*scale), round(width*scale)) uint8 probability times 255.
        """
        return warp_mask_to_image(self.mask_roi, self.T_image_from_roi, image_size, scale)


def warp_mask_to_image(
    mask_roi: npt.ArrayLike,
    t_image_from_roi: npt.ArrayLike,
    image_size: tuple[int, int],
    scale: float = 1.0,
) -> UInt8Array:
    """Inverse-warp a (256, 256) ROI probability mask to (a scaled copy of) the image.

    Args:
        mask_roi: (256, 256) float probability in [0, 1], ROI pixels.
        t_image_from_roi: (2, 3) affine, ROI pixels -> image pixels.
        image_size: (width, height) of the image, pixels.
        scale: output pixels per image pixel.

    Returns:
        (round(height*scale), round(width*scale)) uint8 probability times 255, zero outside the ROI.
    """
    w, h = image_size
    ow, oh = max(1, round(w * scale)), max(1, round(h * scale))
    t_out_from_roi = np.asarray(t_image_from_roi, dtype=np.float64) * scale
    m = np.asarray(mask_roi, dtype=np.float32)
    out = cv2.warpAffine(
        m,
        t_out_from_roi,
        (ow, oh),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0.0,),
    )
    return np.asarray(np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8))


def decode_landmarks(
    landmarks: npt.ArrayLike,
    flag: npt.ArrayLike,
    mask_logits: npt.ArrayLike,
    heatmap_logits: npt.ArrayLike | None,
    world: npt.ArrayLike,
    crop: RoiCrop,
) -> LandmarkResult:
    """Decode the landmark model's outputs to image pixels and metres (``pose-models.md`` 7.6-7.8).

    Args:
        landmarks: (1, 195) float, 39 x (x, y, z, visibility logit, presence logit), ROI pixels.
        flag: (1, 1) float person-presence flag, already in [0, 1].
        mask_logits: (1, 256, 256, 1) float segmentation logits in the ROI.
        heatmap_logits: (1, 64, 64, 39) float heatmap logits, or None to skip refinement.
        world: (1, 117) float, 39 x 3 metres in the rotated ROI frame.
        crop: the crop the model ran on.

    Returns:
        The decoded result.
    """
    lm = np.asarray(landmarks, dtype=np.float64).reshape(NUM_POINTS, 5)
    xy_roi = lm[:, :2].copy()
    if heatmap_logits is not None:
        xy_roi[:NUM_LANDMARKS] = refine_from_heatmap(xy_roi[:NUM_LANDMARKS], heatmap_logits)
    xy_img = apply_affine(crop.T_image_from_roi, xy_roi)
    z_img = lm[:, 2] * crop.roi.side / LANDMARK_SIZE
    keypoints = np.concatenate([xy_img[:NUM_LANDMARKS], z_img[:NUM_LANDMARKS, None]], axis=1)
    flag_value = float(np.asarray(flag, dtype=np.float64).reshape(-1)[0])
    next_roi = roi_from_keypoints(xy_img[33], xy_img[34], flag_value)
    w = np.asarray(world, dtype=np.float64).reshape(NUM_POINTS, 3)[:NUM_LANDMARKS]
    c, s = math.cos(crop.roi.rotation), math.sin(crop.roi.rotation)
    r_image_from_roi = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    mask = sigmoid(np.asarray(mask_logits).reshape(LANDMARK_SIZE, LANDMARK_SIZE)).astype(np.float32)
    return LandmarkResult(
        keypoints=keypoints,
        visibility=sigmoid(lm[:NUM_LANDMARKS, 3]),
        presence=sigmoid(lm[:NUM_LANDMARKS, 4]),
        flag=flag_value,
        world=w @ r_image_from_roi.T,
        next_roi=next_roi,
        roi=crop.roi,
        mask_roi=mask,
        T_image_from_roi=crop.T_image_from_roi,
    )


# ---------------------------------------------------------------------------------------------------
# Runtime

#: Landmark model variants: the three models, and each with flip averaging (:func:`average_flipped`).
VARIANTS: tuple[str, ...] = ("lite", "full", "heavy", "lite_flip", "full_flip", "heavy_flip")


def split_variant(variant: str) -> tuple[str, bool]:
    """("full_flip" -> ("full", True)): the landmark model's name and whether flip averaging is on.

    Raises:
        SolverInputError: not one of :data:`VARIANTS`.
    """
    if variant not in VARIANTS:
        raise SolverInputError(
            f"unknown BlazePose variant {variant!r}; available: {', '.join(repr(v) for v in VARIANTS)}"
        )
    base, _, flip = variant.partition("_")
    return base, flip == "flip"


class BlazePose:
    """Detector + landmark model behind onnxruntime-like sessions.

    Args:
        detector: session of ``pose_detection`` (input ``input_1`` (1, 224, 224, 3)).
        landmark: session of ``pose_landmark_{lite,full,heavy}`` (input ``input_1`` (1, 256, 256, 3)).
        detector_outputs: output names (boxes, scores).
        landmark_outputs: output names (landmarks, flag, mask, heatmap, world).
        input_name: the models' input name.
        refine: apply heatmap refinement.
        flip_average: also run the landmark model on the mirrored crop and average the two (labels swapped
            back, x mirrored): test-time augmentation, twice the landmark model's time.
    """

    def __init__(
        self,
        detector: Session,
        landmark: Session,
        *,
        detector_outputs: Sequence[str] = DETECTOR_OUTPUTS,
        landmark_outputs: Sequence[str] = LANDMARK_OUTPUTS,
        input_name: str = INPUT_NAME,
        refine: bool = True,
        flip_average: bool = False,
    ) -> None:
        self.flip_average = flip_average
        self.detector = detector
        self.landmark = landmark
        self.detector_outputs = list(detector_outputs)
        self.landmark_outputs = list(landmark_outputs)
        self.input_name = input_name
        self.refine = refine

    @classmethod
    def from_models(
        cls, variant: str = "full", *, threads: int | None = None, flip_average: bool = False
    ) -> BlazePose:
        """Load the converted ONNX models via ``solvers.source.pose_models`` (imports onnxruntime lazily).

        Args:
            variant: landmark model, one of :data:`VARIANTS` ("lite", "full", "heavy", each also with
                "_flip": flip averaging on).
            threads: onnxruntime intra-op threads per session (None: ``pose_models.DEFAULT_THREADS``).
            flip_average: see the class (on also when the variant ends in "_flip").

        Raises:
            SolverInputError: unknown variant.
            ModelFileError: (from pose_models) a model file is missing.
        """
        base, flip = split_variant(variant)
        from . import pose_models  # lazy: pulls in onnxruntime

        n = pose_models.DEFAULT_THREADS if threads is None else threads
        return cls(
            pose_models.load_session("pose_detection", threads=n),
            pose_models.load_session(f"pose_landmark_{base}", threads=n),
            flip_average=flip_average or flip,
        )

    def detect(
        self,
        image_bgr: npt.ArrayLike,
        *,
        threshold: float = SCORE_THRESHOLD,
        iou_threshold: float = NMS_IOU,
    ) -> list[Detection]:
        """Run the person detector on a whole image.

        Args:
            image_bgr: (H, W, 3) uint8 BGR image.
            threshold: minimum sigmoid score.
            iou_threshold: weighted-NMS merge threshold.

        Returns:
            Detections after weighted NMS, image pixels, highest score first.
        """
        tensor, lb = letterbox(image_bgr)
        boxes, scores = self.detector.run(self.detector_outputs, {self.input_name: tensor})[:2]
        return weighted_nms(decode_detections(boxes, scores, lb, threshold=threshold), iou_threshold)

    def landmarks(self, image_bgr: npt.ArrayLike, roi: Roi) -> LandmarkResult:
        """Run the landmark model on one ROI.

        Args:
            image_bgr: (H, W, 3) uint8 BGR image.
            roi: the region, image pixels.

        Returns:
            The decoded landmarks, world landmarks and ROI mask.
        """
        crop = crop_roi(image_bgr, roi)
        lm, flag, mask, heat, world = self.raw_landmarks(crop.tensor)
        return decode_landmarks(lm, flag, mask, heat if self.refine else None, world, crop)

    def raw_landmarks(self, tensor: npt.ArrayLike) -> Sequence[npt.ArrayLike]:
        """The landmark model's five raw outputs on a crop tensor (see :func:`average_flipped`'s shapes).

        With ``flip_average`` they are averaged with the mirrored crop's.

        Args:
            tensor: (1, 256, 256, 3) float32 RGB in [0, 1] (:attr:`RoiCrop.tensor`).
        """
        out = self.landmark.run(self.landmark_outputs, {self.input_name: tensor})[:5]
        if not self.flip_average:
            return out
        t = np.asarray(tensor)
        mirrored = self.landmark.run(
            self.landmark_outputs, {self.input_name: np.ascontiguousarray(t[:, :, ::-1])}
        )[:5]
        return average_flipped(out, mirrored)


#: Point index of each point's mirror image: left and right landmarks swapped, the centre points kept.
FLIP_PERMUTATION: tuple[int, ...] = (
    0, 4, 5, 6, 1, 2, 3, 8, 7, 10, 9,
    *(i + d for i in range(11, 33, 2) for d in (1, 0)),
    33, 34, 37, 38, 35, 36,  # the ROI centre and scale points; the auxiliary points are two left/right pairs
)  # fmt: skip


def average_flipped(
    outputs: Sequence[npt.ArrayLike], mirrored: Sequence[npt.ArrayLike]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The landmark model's raw outputs on a crop averaged with its outputs on the mirrored crop.

    The mirrored run's points are mapped back (x to ``LANDMARK_SIZE - x`` in the ROI, world x negated, left
    and right swapped by :data:`FLIP_PERMUTATION`; masks and heatmaps mirrored back, heatmap channels
    swapped), then every output is the mean of the two (visibility and presence as logits).

    Args:
        outputs: (landmarks (1, 195), flag (1, 1), mask (1, 256, 256, 1), heatmap (1, 64, 64, 39),
            world (1, 117)) of the crop, ROI pixels / logits / metres.
        mirrored: the same of the mirrored crop.

    Returns:
        The averaged five outputs, same shapes, float64.
    """
    perm = np.asarray(FLIP_PERMUTATION)
    lm, flag, mask, heat, world = (np.asarray(o, dtype=np.float64) for o in outputs)
    lm2, flag2, mask2, heat2, world2 = (np.asarray(o, dtype=np.float64) for o in mirrored)
    p2 = lm2.reshape(NUM_POINTS, 5)[perm].copy()
    p2[:, 0] = LANDMARK_SIZE - p2[:, 0]
    w2 = world2.reshape(NUM_POINTS, 3)[perm].copy()
    w2[:, 0] = -w2[:, 0]
    h2 = heat2[:, :, ::-1, :][..., perm] if heat2.shape[-1] == NUM_POINTS else heat2[:, :, ::-1, :]
    return (
        0.5 * (lm + p2.reshape(lm.shape)),
        0.5 * (flag + flag2),
        0.5 * (mask + mask2[:, :, ::-1]),
        0.5 * (heat + h2),
        0.5 * (world + w2.reshape(world.shape)),
    )


def detection_roi(det: Detection) -> Roi:
    """ROI of a detection from its keypoints 0/1, score = detection score."""
    return roi_from_keypoints(det.keypoints[0], det.keypoints[1], det.score)
