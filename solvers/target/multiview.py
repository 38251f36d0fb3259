"""Calibrated multi-view geometry: calibration, robust triangulation, MPJPE.

No bpy. World frame: the calibration's (Qualisys: Z up), millimetres. Camera frame: OpenCV's (x right,
y down, z forward), millimetres: ``X_cam = R_cam_from_world @ X_world + t_cam_from_world``. Image
pixels: origin at the top-left corner of the top-left pixel, u right, v down. Lens distortion is the
Brown model on normalised image coordinates, OpenCV's order ``(k1, k2, p1, p2, k3)``.

Qualisys ``.qca`` convention (checked on the Pose2Sim demo by triangulating BlazePose keypoints from 4
views and reprojecting them into every view, see BENCHMARKS.md):

* ``<transform>`` holds the camera's position ``(x, y, z)`` in the world (mm) and a rotation
  ``M = [[r11, r12, r13], [r21, r22, r23], [r31, r32, r33]]`` whose *rows* are the axes of Qualisys'
  camera frame (x right, y up, looking along -z) in the world, i.e. ``M = R_qcam_from_world``. Hence
  ``R_cam_from_world = diag(1, -1, -1) @ M`` in OpenCV's camera frame (as Pose2Sim's ``calib_qca_fun``:
  transpose, world-to-camera, then a half turn about x). The transposed reading ``M.T`` puts the
  points behind most cameras; without the half turn nothing triangulates.
* ``<intrinsic>`` is in sensor sub-pixels, 64 per pixel: ``f = focalLength{U,V} / 64`` and
  ``c = centerPoint{U,V} / 64 - fov_video.{left,top}``.
"""

from __future__ import annotations

import itertools
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import ModelFileError, SolverInputError

#: Qualisys sensor units per image pixel.
QUALISYS_SUBPIXELS = 64.0

#: Qualisys camera frame (x right, y up, looking along -z) to OpenCV's (x right, y down, z forward).
R_CV_FROM_QUALISYS: FloatArray = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraCalibration:
    """One calibrated camera.

    Attributes:
        name: the camera's serial / name in the calibration file.
        image_size: (width, height) pixels of the calibrated field of view.
        k_matrix: (3, 3) float64 intrinsics, pixels.
        distortion: (5,) float64 ``(k1, k2, p1, p2, k3)``, OpenCV's order, normalised coordinates.
        R_cam_from_world: (3, 3) float64 rotation, world -> OpenCV camera frame.
        t_cam_from_world: (3,) float64 translation, millimetres.
    """

    name: str
    image_size: tuple[int, int]
    k_matrix: FloatArray
    distortion: FloatArray
    R_cam_from_world: FloatArray
    t_cam_from_world: FloatArray

    @property
    def projection(self) -> FloatArray:
        """(3, 4) float64 ``K [R | t]``: world mm -> homogeneous undistorted pixels."""
        return np.asarray(
            self.k_matrix @ np.concatenate([self.R_cam_from_world, self.t_cam_from_world[:, None]], axis=1)
        )

    @property
    def centre_world(self) -> FloatArray:
        """(3,) float64 camera centre in the world, millimetres."""
        return np.asarray(-self.R_cam_from_world.T @ self.t_cam_from_world)

    def to_camera(self, points_world: npt.ArrayLike) -> FloatArray:
        """World points into this camera's frame.

        Args:
            points_world: (..., 3) float, millimetres, world frame.

        Returns:
            (..., 3) float64 millimetres, OpenCV camera frame.
        """
        p = np.asarray(points_world, dtype=np.float64)
        return np.asarray(p @ self.R_cam_from_world.T + self.t_cam_from_world)


def _attr(el: ET.Element, key: str, where: str) -> float:
    raw = el.get(key)
    if raw is None:
        raise ModelFileError(f"calibration {where}: <{el.tag}> lacks the attribute '{key}'")
    try:
        return float(raw)
    except ValueError:
        raise ModelFileError(f"calibration {where}: <{el.tag} {key}='{raw}'> is not a number") from None


def parse_qca(source: str | os.PathLike[str]) -> tuple[CameraCalibration, ...]:
    """Parse a Qualisys XML calibration (``.qca`` / ``Calib.qca.txt``).

    Args:
        source: a path to the file, or the XML text itself (a string starting with ``<``).

    Returns:
        The active cameras in file order.

    Raises:
        ModelFileError: the file is missing, not XML, or lacks a camera's transform / intrinsics.
    """
    if isinstance(source, str) and source.lstrip().startswith("<"):
        text, where = source, "text"
    else:
        path = Path(source)
        where = str(path)
        try:
            text = path.read_text(encoding="ascii", errors="replace")
        except OSError as err:
            raise ModelFileError(f"cannot read calibration {path}: {err.strerror}") from None
    try:
        root = ET.fromstring(text.lstrip())
    except ET.ParseError as err:
        raise ModelFileError(f"calibration {where} is not valid XML: {err}") from None
    cams: list[CameraCalibration] = []
    for cam in root.iterfind("cameras/camera"):
        if cam.get("active", "1") == "0":
            continue
        name = cam.get("serial") or f"camera{len(cams) + 1}"
        tr, intr, fov = cam.find("transform"), cam.find("intrinsic"), cam.find("fov_video")
        if tr is None or intr is None or fov is None:
            raise ModelFileError(
                f"calibration {where}: camera '{name}' needs <transform>, <intrinsic> and <fov_video>"
            )
        w = f"{where}, camera '{name}'"
        m = np.array([[_attr(tr, f"r{i}{j}", w) for j in (1, 2, 3)] for i in (1, 2, 3)])
        centre = np.array([_attr(tr, k, w) for k in ("x", "y", "z")])
        left, top = _attr(fov, "left", w), _attr(fov, "top", w)
        width = round(_attr(fov, "right", w) - left + 1)
        height = round(_attr(fov, "bottom", w) - top + 1)
        s = QUALISYS_SUBPIXELS
        fu, fv = _attr(intr, "focalLengthU", w) / s, _attr(intr, "focalLengthV", w) / s
        cu, cv = _attr(intr, "centerPointU", w) / s - left, _attr(intr, "centerPointV", w) / s - top
        k = np.array([[fu, _attr(intr, "skew", w) / s, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
        keys = ("radialDistortion1", "radialDistortion2", "tangentalDistortion1", "tangentalDistortion2")
        dist = np.array([*(_attr(intr, key, w) for key in keys), _attr(intr, "radialDistortion3", w)])
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-4):
            raise ModelFileError(f"calibration {w}: the transform's r11..r33 is not a rotation matrix")
        r = R_CV_FROM_QUALISYS @ m
        cams.append(CameraCalibration(name, (width, height), k, dist, r, -r @ centre))
    if not cams:
        raise ModelFileError(f"calibration {where} has no active <cameras><camera> entry")
    return tuple(cams)


def distort(normalised: npt.ArrayLike, distortion: npt.ArrayLike) -> FloatArray:
    """Apply Brown distortion to normalised image coordinates.

    Args:
        normalised: (..., 2) float, ``(x/z, y/z)`` in the camera frame.
        distortion: (5,) ``(k1, k2, p1, p2, k3)``.

    Returns:
        (..., 2) float64 distorted normalised coordinates.
    """
    p = np.asarray(normalised, dtype=np.float64)
    k1, k2, p1, p2, k3 = np.asarray(distortion, dtype=np.float64)
    x, y = p[..., 0], p[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_pixels(cam: CameraCalibration, pixels: npt.ArrayLike, iterations: int = 20) -> FloatArray:
    """Remove lens distortion from pixel coordinates (fixed-point iteration, as OpenCV does).

    Args:
        cam: the camera.
        pixels: (..., 2) float, distorted image pixels.
        iterations: fixed-point steps.

    Returns:
        (..., 2) float64 undistorted pixels (the ideal pinhole image under ``cam.k_matrix``).
    """
    k = cam.k_matrix
    uv = np.asarray(pixels, dtype=np.float64)
    yd = (uv[..., 1] - k[1, 2]) / k[1, 1]
    xd = (uv[..., 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
    target = np.stack([xd, yd], axis=-1)
    p = target.copy()
    for _ in range(iterations):
        p = p + (target - distort(p, cam.distortion))
    return np.stack(
        [k[0, 0] * p[..., 0] + k[0, 1] * p[..., 1] + k[0, 2], k[1, 1] * p[..., 1] + k[1, 2]], axis=-1
    )


def project_points(
    cam: CameraCalibration, points_world: npt.ArrayLike, *, with_distortion: bool = True
) -> FloatArray:
    """Project world points into a camera's image.

    Args:
        cam: the camera.
        points_world: (..., 3) float, millimetres, world frame (in front of the camera).
        with_distortion: apply the lens distortion (the real image) or not (the ideal pinhole image).

    Returns:
        (..., 2) float64 pixels.
    """
    pc = cam.to_camera(points_world)
    n = pc[..., :2] / np.maximum(pc[..., 2:3], 1e-9)
    if with_distortion:
        n = distort(n, cam.distortion)
    k = cam.k_matrix
    return np.stack(
        [k[0, 0] * n[..., 0] + k[0, 1] * n[..., 1] + k[0, 2], k[1, 1] * n[..., 1] + k[1, 2]], axis=-1
    )


def triangulate_dlt(
    projections: npt.ArrayLike,
    pixels: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
    *,
    reweight: int = 2,
) -> FloatArray:
    """Weighted linear (DLT) triangulation, batched, with Hartley-Sturm depth reweighting.

    Each view contributes two rows ``w (u P_3 - P_1) / d``, ``w (v P_3 - P_2) / d``; the point is the
    right singular vector of the smallest singular value. ``d`` starts as the row norm and is then the
    point's projective depth ``P_3 · X`` from the previous solve (``reweight`` times), which turns the
    algebraic residual into the pixel residual to first order.

    Args:
        projections: (V, 3, 4) float projection matrices (world -> undistorted pixels).
        pixels: (..., V, 2) float undistorted pixels.
        weights: (..., V) float >= 0 per-view weights (0 = view unused); None for all 1.
        reweight: depth reweighting passes.

    Returns:
        (..., 3) float64 world points; NaN where fewer than 2 views have a positive weight.

    Raises:
        SolverInputError: inconsistent shapes.
    """
    pm = np.asarray(projections, dtype=np.float64)
    uv = np.asarray(pixels, dtype=np.float64)
    if pm.ndim != 3 or pm.shape[1:] != (3, 4) or uv.shape[-2:] != (pm.shape[0], 2):
        raise SolverInputError(
            f"triangulate_dlt needs projections (V, 3, 4) and pixels (..., V, 2), "
            f"got {pm.shape} and {uv.shape}"
        )
    w = (
        np.ones(uv.shape[:-1])
        if weights is None
        else np.broadcast_to(np.asarray(weights, np.float64), uv.shape[:-1])
    )
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    rows = np.nan_to_num(
        np.stack([uv[..., 0:1] * pm[:, 2] - pm[:, 0], uv[..., 1:2] * pm[:, 2] - pm[:, 1]], axis=-2)
    )  # (..., V, 2, 4)
    # Condition the homogeneous coordinate: world units (mm) are much larger than 1.
    scale = max(float(np.abs(pm[:, :, 3]).max() / max(np.abs(pm[:, :, :3]).max(), 1e-12)), 1.0)
    cond = np.array([scale, scale, scale, 1.0])
    depth = np.linalg.norm(rows, axis=-1).max(axis=-1)  # (..., V)
    x = np.zeros((*uv.shape[:-2], 3))
    for it in range(reweight + 1):
        a = rows * (w / np.maximum(depth, 1e-12))[..., None, None]
        _, _, vt = np.linalg.svd(a.reshape(*a.shape[:-3], -1, 4) * cond)
        h = vt[..., -1, :] * cond
        with np.errstate(divide="ignore", invalid="ignore"):
            x = h[..., :3] / h[..., 3:4]
        if it < reweight:
            xh = np.concatenate([x, np.ones((*x.shape[:-1], 1))], axis=-1)
            d = np.abs(np.einsum("vk,...k->...v", pm[:, 2], xh))
            depth = np.where(np.isfinite(d) & (d > 1e-9), d, depth)
    enough = np.sum(w > 0, axis=-1) >= 2
    return np.where(enough[..., None], x, np.nan)


@dataclass(frozen=True)
class Triangulation:
    """Robust triangulation of keypoints seen by several cameras.

    Attributes:
        points: (F, J, 3) float64 millimetres, world frame; NaN where fewer than 2 views agree.
        inliers: (F, J, V) bool, the views kept for each point.
        reprojection_px: (F, J, V) float64 reprojection error in each view (distorted image), pixels;
            NaN where the view had no observation.
        weights: (F, J, V) float64 final per-view weights.
    """

    points: FloatArray
    inliers: npt.NDArray[np.bool_]
    reprojection_px: FloatArray
    weights: FloatArray

    @property
    def valid(self) -> npt.NDArray[np.bool_]:
        """(F, J) bool: triangulated from at least two inlier views."""
        return np.asarray(np.isfinite(self.points).all(axis=-1))

    def view_rms_px(self) -> FloatArray:
        """(V,) RMS reprojection error of each view over its inlier observations, pixels."""
        e = np.where(self.inliers & self.valid[..., None], self.reprojection_px, np.nan)
        return np.asarray(np.sqrt(np.nanmean(e.reshape(-1, e.shape[-1]) ** 2, axis=0)))


def _reprojection(cams: tuple[CameraCalibration, ...], x: FloatArray, uv: FloatArray) -> FloatArray:
    """(..., V) pixel error of points x (..., 3) against observed distorted pixels uv (..., V, 2)."""
    out = np.full(uv.shape[:-1], np.nan)
    for v, cam in enumerate(cams):
        depth = cam.to_camera(x)[..., 2]
        e = np.linalg.norm(project_points(cam, x) - uv[..., v, :], axis=-1)
        out[..., v] = np.where(depth > 0, e, np.inf)
    return out


def triangulate_robust(
    cams: tuple[CameraCalibration, ...] | list[CameraCalibration],
    pixels: npt.ArrayLike,
    visibility: npt.ArrayLike,
    *,
    min_visibility: float = 0.3,
    threshold_px: float = 25.0,
    irls_iterations: int = 3,
) -> Triangulation:
    """Triangulate with visibility weights, RANSAC over view pairs and Cauchy reweighting.

    For every point, each pair of usable views (visibility >= ``min_visibility``) gives a candidate; the
    one with the largest visibility-weighted inlier count (reprojection below ``threshold_px``, ties
    broken by the smaller summed inlier error) wins. The point is then re-triangulated from its inliers
    with weights ``visibility / (1 + (e / threshold_px * 2)²)``, ``irls_iterations`` times.

    Args:
        cams: V calibrated cameras.
        pixels: (F, J, V, 2) float observed image pixels (with lens distortion).
        visibility: (F, J, V) float in [0, 1] per-observation confidence; NaN or 0 = unseen.
        min_visibility: observations below this are not used.
        threshold_px: inlier threshold on the reprojection error, pixels.
        irls_iterations: robust reweighting steps after the RANSAC choice.

    Returns:
        Triangulation.

    Raises:
        SolverInputError: shapes disagree or fewer than two cameras.
    """
    cams = tuple(cams)
    uv = np.asarray(pixels, dtype=np.float64)
    vis = np.asarray(visibility, dtype=np.float64)
    n_v = len(cams)
    if n_v < 2 or uv.ndim != 4 or uv.shape[2:] != (n_v, 2) or vis.shape != uv.shape[:3]:
        raise SolverInputError(
            f"triangulate_robust needs >= 2 cameras, pixels (F, J, V, 2) and visibility (F, J, V) with "
            f"V = {n_v}; got pixels {uv.shape}, visibility {vis.shape}"
        )
    pm = np.stack([c.projection for c in cams])
    und = np.stack([undistort_pixels(c, uv[:, :, v]) for v, c in enumerate(cams)], axis=2)
    usable = np.isfinite(vis) & (vis >= min_visibility) & np.isfinite(und).all(axis=-1)
    w0 = np.where(usable, vis, 0.0)
    best_score = np.full(vis.shape[:2], -1.0)
    best_err = np.full(vis.shape[:2], np.inf)
    best_in = np.zeros(vis.shape, dtype=bool)
    for a, b in itertools.combinations(range(n_v), 2):
        mask = np.zeros(n_v)
        mask[[a, b]] = 1.0
        x = triangulate_dlt(pm, und, w0 * mask)
        err = _reprojection(cams, x, uv)
        inl = usable & (err < threshold_px)
        inl &= (inl[..., a] & inl[..., b])[..., None]
        score = np.sum(np.where(inl, w0, 0.0), axis=-1)
        tot = np.sum(np.where(inl, err, 0.0), axis=-1)
        better = (score > best_score + 1e-9) | ((np.abs(score - best_score) <= 1e-9) & (tot < best_err))
        better &= np.isfinite(x).all(axis=-1) & (inl.sum(axis=-1) >= 2)
        best_score = np.where(better, score, best_score)
        best_err = np.where(better, tot, best_err)
        best_in = np.where(better[..., None], inl, best_in)
    w = np.where(best_in, w0, 0.0)
    x = triangulate_dlt(pm, und, w)
    for _ in range(irls_iterations):
        err = _reprojection(cams, x, uv)
        best_in = usable & (err < threshold_px) & (best_in.sum(axis=-1, keepdims=True) >= 2)
        w = np.where(best_in, w0 / (1.0 + (2.0 * np.nan_to_num(err, posinf=1e9) / threshold_px) ** 2), 0.0)
        x = triangulate_dlt(pm, und, w)
    err = _reprojection(cams, x, uv)
    err = np.where(usable, err, np.nan)
    ok = np.isfinite(x).all(axis=-1) & (best_in.sum(axis=-1) >= 2)
    x = np.where(ok[..., None], x, np.nan)
    return Triangulation(points=x, inliers=best_in & ok[..., None], reprojection_px=err, weights=w)


@dataclass(frozen=True)
class Similarity:
    """``target ≈ scale * source @ R.T + t`` (a similarity transform).

    Attributes:
        R: (3, 3) float64 rotation.
        scale: positive scale.
        t: (3,) float64 translation, in the target's units.
    """

    R: FloatArray
    scale: float
    t: FloatArray

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """(..., 3) points of the source frame mapped into the target frame."""
        return np.asarray(self.scale * np.asarray(points, dtype=np.float64) @ self.R.T + self.t)


def procrustes(source: npt.ArrayLike, target: npt.ArrayLike, *, with_scale: bool = True) -> Similarity:
    """Least-squares similarity (Umeyama) mapping ``source`` points onto ``target``.

    Args:
        source: (N, 3) float points, N >= 3, not all collinear.
        target: (N, 3) float corresponding points.
        with_scale: solve the scale too (else scale = 1, a rigid transform).

    Returns:
        Similarity minimising ``Σ |scale R s_i + t - t_i|²``.

    Raises:
        SolverInputError: shapes differ or fewer than 3 points.
    """
    s = np.asarray(source, dtype=np.float64)
    d = np.asarray(target, dtype=np.float64)
    if s.shape != d.shape or s.ndim != 2 or s.shape[1] != 3 or s.shape[0] < 3:
        raise SolverInputError(f"procrustes needs two (N >= 3, 3) arrays, got {s.shape} and {d.shape}")
    ms, md = s.mean(axis=0), d.mean(axis=0)
    s0, d0 = s - ms, d - md
    u, sv, vt = np.linalg.svd(d0.T @ s0)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    r = u @ fix @ vt
    var = float(np.sum(s0 * s0))
    scale = float(np.sum(sv * np.diag(fix)) / var) if with_scale and var > 0 else 1.0
    return Similarity(R=r, scale=scale, t=md - scale * r @ ms)


def pa_mpjpe(pred: npt.ArrayLike, ref: npt.ArrayLike) -> FloatArray:
    """Per-frame Procrustes-aligned MPJPE (similarity with scale, fitted per frame).

    Args:
        pred: (F, J, 3) float estimated joints, any frame and unit scale.
        ref: (F, J, 3) float reference joints; the result is in its units. NaN joints are ignored.

    Returns:
        (F,) float64 mean joint error after alignment; NaN for frames with fewer than 3 joints.
    """
    p = np.asarray(pred, dtype=np.float64)
    r = np.asarray(ref, dtype=np.float64)
    if p.shape != r.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise SolverInputError(f"pa_mpjpe needs two (F, J, 3) arrays, got {p.shape} and {r.shape}")
    out = np.full(p.shape[0], np.nan)
    for f in range(p.shape[0]):
        ok = np.isfinite(p[f]).all(axis=1) & np.isfinite(r[f]).all(axis=1)
        if ok.sum() >= 3:
            sim = procrustes(p[f, ok], r[f, ok])
            out[f] = float(np.mean(np.linalg.norm(sim.apply(p[f, ok]) - r[f, ok], axis=1)))
    return out


def mpjpe_root_aligned(pred: npt.ArrayLike, ref: npt.ArrayLike, root: npt.ArrayLike) -> FloatArray:
    """Per-frame MPJPE after subtracting each skeleton's root (same frame and units required).

    Args:
        pred: (F, J, 3) float estimated joints.
        ref: (F, J, 3) float reference joints, same frame and units.
        root: indices into J whose mean is the root (e.g. the two hips).

    Returns:
        (F,) float64 mean joint error; NaN joints are ignored.
    """
    p = np.asarray(pred, dtype=np.float64)
    r = np.asarray(ref, dtype=np.float64)
    if p.shape != r.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise SolverInputError(f"mpjpe_root_aligned needs two (F, J, 3) arrays, got {p.shape} and {r.shape}")
    idx = np.asarray(root, dtype=np.int64)
    e = np.linalg.norm(
        (p - p[:, idx].mean(axis=1, keepdims=True)) - (r - r[:, idx].mean(axis=1, keepdims=True)), axis=-1
    )
    with np.errstate(all="ignore"):
        return np.asarray(np.nanmean(np.where(np.isfinite(e), e, np.nan), axis=1))
