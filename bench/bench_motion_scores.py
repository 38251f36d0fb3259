"""Scores of ``batch.py bench-motion`` and its offline re-run (:func:`rescore`), no Blender.

``python bench/bench_motion_scores.py DIR/arrays.npz`` re-runs the estimator on a bench's saved track
and prints the scores. Frames: world = Blender's (Z up, metres, floor z = 0); camera = OpenCV's.

Alignment (also written into the report):
    * ``root_err_mm``: the estimate lives in its own world (floor from its feet, X along the camera's
      right); its ``T_world_from_cam`` and the true one give ``T_true_from_est = T_true_world_from_cam @
      inv(T_est_world_from_cam)``, which maps the estimated pelvis into the true world (equivalently: both
      are compared in the camera frame). Mean distance of the SMPL pelvis joint over frames.
    * ``root_err_mm_raw``: the hip-centred BlazePose world landmarks, rotated by the true camera rotation,
      placed per frame by the same linear least-squares translation the estimator starts from
      (``motion_fit.initial_translation``: the translation that best reprojects the 2D keypoints, weights
      = visibility >= 0.3); compared at the mid-hip (BlazePose's origin) with the mean of the true SMPL
      hip joints.
    * ``mpjpe_mm`` / ``mpjpe_mm_raw``: both skeletons translated so that their mid-hip (mean of the two hip
      joints) coincides with the truth's, in the true world orientation (no rotation fitted).
    * ``pa_mpjpe_mm`` / ``pa_mpjpe_mm_raw``: per frame, the best similarity transform (rotation, uniform
      scale, translation; Umeyama) of the predicted joints onto the truth.
    * ``accel_err`` / ``accel_err_raw``: mean over frames 1..F-2 and joints of |second difference of
      prediction - second difference of truth|, mid-hip-aligned joints, mm/frame².
    * ``pa_mpjpe_mm_occluded`` / ``pa_mpjpe_mm_visible`` (and ``_raw``): the per-joint errors of
      ``pa_mpjpe_mm`` (the same per-frame similarity, fitted on all 12 joints), split by that joint's
      BlazePose visibility in that frame (< 0.5: occluded); None when a set is empty.
      ``occluded_fraction``: the share of joint-frames with visibility < 0.5.
"""

from __future__ import annotations

import importlib
import importlib.util
import runpy
import sys
import time
from pathlib import Path

import numpy as np

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

#: The common joint set (SMPL names); BlazePose landmark indices of the same joints follow.
EVAL_JOINTS = (
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
BLAZEPOSE_INDEX = (11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
#: The score keys of :func:`scores` (and of :func:`rescore`), in report order.
SCORE_KEYS = (
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err", "pa_mpjpe_mm_occluded", "pa_mpjpe_mm_visible",
    "pa_mpjpe_mm_raw", "mpjpe_mm_raw", "root_err_mm_raw", "accel_err_raw",
    "pa_mpjpe_mm_occluded_raw", "pa_mpjpe_mm_visible_raw", "occluded_fraction",
)  # fmt: skip
#: BlazePose visibility below which a joint counts as occluded in the split scores.
OCCLUDED_BELOW = 0.5


def _sub(pkg, name):
    return importlib.import_module(f"{pkg.__name__}.{name}")


# ------------------------------------------------------------------------------------------- metrics
def umeyama(pred, true):
    """Per-frame similarity alignment of ``pred`` onto ``true``.

    Args:
        pred: (F, J, 3) float, metres.
        true: (F, J, 3) float, metres.

    Returns:
        (F, J, 3) aligned prediction.
    """
    mp, mt = pred.mean(axis=1, keepdims=True), true.mean(axis=1, keepdims=True)
    p, t = pred - mp, true - mt
    cov = np.einsum("fji,fjk->fik", t, p)  # (F, 3, 3) true x pred
    u, s, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones_like(s)
    fix[:, -1] = d
    rot = u @ (fix[:, :, None] * vt)
    var = np.sum(p**2, axis=(1, 2))
    scale = np.sum(s * fix, axis=1) / np.maximum(var, 1e-12)
    return scale[:, None, None] * np.einsum("fik,fjk->fji", rot, p) + mt


def joint_errors(pred, true, pred_root, true_root):
    """PA-MPJPE, root-aligned MPJPE, root error (mm) and acceleration error (mm/frame²).

    Args:
        pred: (F, J, 3) predicted joints, metres, true world.
        true: (F, J, 3) true joints, metres, world.
        pred_root: (F, 3) predicted root, metres, true world.
        true_root: (F, 3) true root, metres, world.
    """
    hips = [EVAL_JOINTS.index("left_hip"), EVAL_JOINTS.index("right_hip")]
    p_rel = pred - pred[:, hips].mean(axis=1, keepdims=True)
    t_rel = true - true[:, hips].mean(axis=1, keepdims=True)
    mpjpe = np.linalg.norm(p_rel - t_rel, axis=-1).mean()
    pa = np.linalg.norm(umeyama(pred, true) - true, axis=-1).mean()
    root = np.linalg.norm(pred_root - true_root, axis=-1).mean()
    acc = np.diff(p_rel, 2, axis=0) - np.diff(t_rel, 2, axis=0)
    accel = np.linalg.norm(acc, axis=-1).mean() if len(acc) else 0.0
    return 1e3 * float(pa), 1e3 * float(mpjpe), 1e3 * float(root), 1e3 * float(accel)


def visibility_split(pred, true, visibility, below=OCCLUDED_BELOW):
    """PA-MPJPE over occluded and over visible joint-frames (mm), and the occluded share.

    The per-frame similarity of :func:`umeyama` is fitted on all J joints (as for ``pa_mpjpe_mm``);
    its per-joint errors are then split by ``visibility < below``.

    Args:
        pred: (F, J, 3) predicted joints, metres.
        true: (F, J, 3) true joints, metres.
        visibility: (F, J) BlazePose visibility of the same joints, [0, 1].
        below: visibility under which a joint-frame counts as occluded.

    Returns:
        (occluded mm or None when no joint-frame is occluded, visible mm or None when none is
        visible, occluded fraction in [0, 1]).
    """
    err = np.linalg.norm(umeyama(pred, true) - true, axis=-1)  # (F, J) metres
    occluded = np.asarray(visibility) < below
    occ = 1e3 * float(err[occluded].mean()) if occluded.any() else None
    vis = 1e3 * float(err[~occluded].mean()) if (~occluded).any() else None
    return occ, vis, float(occluded.mean())


def scores(true_world, est_world, raw_world, visibility, joint_names):
    """Every score of the report (:data:`SCORE_KEYS`), unrounded: the estimate's, then the raw landmarks'.

    Args:
        true_world: (F, 24, 3) true SMPL joints, metres, world.
        est_world: (F, 24, 3) estimated SMPL joints, metres, mapped into the true world.
        raw_world: (F, 33, 3) BlazePose world landmarks placed in the true world (:func:`raw_world`).
        visibility: (F, 33) BlazePose visibility.
        joint_names: the 24 SMPL joint names.

    Returns:
        dict of :data:`SCORE_KEYS`: mm, mm/frame² (accel), None for an empty occluded or visible set.
    """
    sel = [joint_names.index(j) for j in EVAL_JOINTS]
    hips = [joint_names.index("left_hip"), joint_names.index("right_hip")]
    true_j = true_world[:, sel]
    vis = np.asarray(visibility)[:, list(BLAZEPOSE_INDEX)]
    est = joint_errors(est_world[:, sel], true_j, est_world[:, 0], true_world[:, 0])
    raw_j = raw_world[:, list(BLAZEPOSE_INDEX)]
    raw_hip = raw_j[:, [EVAL_JOINTS.index("left_hip"), EVAL_JOINTS.index("right_hip")]].mean(axis=1)
    raw = joint_errors(raw_j, true_j, raw_hip, true_world[:, hips].mean(axis=1))
    occ, vis_mm, frac = visibility_split(est_world[:, sel], true_j, vis)
    occ_raw, vis_raw, _ = visibility_split(raw_j, true_j, vis)
    return dict(zip(SCORE_KEYS, (*est, occ, vis_mm, *raw, occ_raw, vis_raw, frac), strict=True))


def rounded_scores(values):
    """:func:`scores` rounded as report.json writes them (mm 0.01, accel 0.001, fraction 0.0001)."""
    digits = {"accel_err": 3, "accel_err_raw": 3, "occluded_fraction": 4}
    return {k: None if values[k] is None else round(values[k], digits.get(k, 2)) for k in SCORE_KEYS}


def raw_translation(world, keypoints, visibility, k_matrix, min_visibility=0.3):
    """Per-frame camera-frame translation of hip-centred landmarks that best reprojects the 2D keypoints.

    The linear least squares of ``motion_fit.initial_translation`` with the landmarks as the points:
    ``(q + t)_x - u (q + t)_z = 0`` and ``(q + t)_y - v (q + t)_z = 0`` per landmark, weighted by visibility.

    Args:
        world: (F, 33, 3) BlazePose world landmarks, metres, camera-aligned, hip-centred.
        keypoints: (F, 33, 2) pixels.
        visibility: (F, 33) in [0, 1].
        k_matrix: (3, 3) intrinsics.
        min_visibility: landmarks below it get weight 0.

    Returns:
        (F, 3) metres, OpenCV camera frame (NaN-free: frames without 2 landmarks get the mean).
    """
    n = world.shape[0]
    out = np.full((n, 3), np.nan)
    for i in range(n):
        w = np.where(visibility[i] >= min_visibility, visibility[i], 0.0)
        ok = w > 0
        if ok.sum() < 2:
            continue
        u = (keypoints[i, ok, 0] - k_matrix[0, 2]) / k_matrix[0, 0]
        v = (keypoints[i, ok, 1] - k_matrix[1, 2]) / k_matrix[1, 1]
        q = world[i, ok]
        one, zero = np.ones_like(u), np.zeros_like(u)
        a = np.concatenate([np.stack([one, zero, -u], 1), np.stack([zero, one, -v], 1)])
        rhs = np.concatenate([u * q[:, 2] - q[:, 0], v * q[:, 2] - q[:, 1]])
        sw = np.sqrt(np.concatenate([w[ok], w[ok]]))
        out[i] = np.linalg.lstsq(a * sw[:, None], rhs * sw, rcond=None)[0]
    bad = np.isnan(out[:, 0])
    out[bad] = np.nanmean(out, axis=0) if not bad.all() else 0.0
    return out


def raw_world(world, keypoints, visibility, k_matrix, t_world_from_cam):
    """The hip-centred BlazePose world landmarks placed in the true world.

    Rotated by the true camera rotation and translated per frame by :func:`raw_translation`.

    Args:
        world: (F, 33, 3) BlazePose world landmarks, metres, camera-aligned, hip-centred.
        keypoints: (F, 33, 2) pixels.
        visibility: (F, 33) in [0, 1].
        k_matrix: (3, 3) intrinsics.
        t_world_from_cam: (4, 4) true camera pose, OpenCV axes.

    Returns:
        (F, 33, 3) metres, world.
    """
    t_cam = raw_translation(world, keypoints, visibility, k_matrix)
    pts = world + t_cam[:, None]
    return pts @ t_world_from_cam[:3, :3].T + t_world_from_cam[:3, 3]


def estimate_world(kin, parents, rest_joints, est, t_world_from_cam):
    """The estimate's SMPL joints mapped into the true world through the two cameras.

    Args:
        kin: the ``solvers.body.kinematics`` module.
        parents: (24,) SMPL parent indices.
        rest_joints: (24, 3) rest joints of the estimate's body, metres, body frame.
        est: the MotionEstimate.
        t_world_from_cam: (4, 4) true camera pose, OpenCV axes.

    Returns:
        (F, 24, 3) metres, true world: ``T_true_world_from_cam @ inv(T_est_world_from_cam)``
        applied to the estimate's world joints.
    """
    fk = kin.forward_kinematics(parents, rest_joints, est.pose, est.trans)
    t_true_from_est = t_world_from_cam @ np.linalg.inv(est.T_world_from_cam)
    t = t_true_from_est @ est.T_world_from_fit
    return fk.joints @ t[:3, :3].T + t[:3, 3]


# ------------------------------------------------------------------------------------------- offline
#: The arrays of arrays.npz that :func:`rescore` reads.
RESCORE_ARRAYS = (
    "keypoints_2d", "visibility", "world_landmarks", "lost", "est_fps", "est_k_matrix", "est_shape",
    "k_matrix", "T_world_from_cam", "true_joints_world",
)  # fmt: skip


def _solvers():
    """The bpy-free ``solvers`` package: the one imported already, else this checkout's (sys.path kept)."""
    mod = sys.modules.get("solvers")
    if mod is None:
        root = Path(__file__).resolve().parents[1] / "solvers"
        spec = importlib.util.spec_from_file_location(
            "solvers", root / "__init__.py", submodule_search_locations=[str(root)]
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules["solvers"] = mod
        spec.loader.exec_module(mod)
    return mod


def rescore(npz_path, settings=None):
    """Re-run the motion estimate on a bench's saved track and score it as the bench does; no Blender.

    Rebuilds what ``doasido.estimate_motion`` passes to ``solvers.source.motion_estimation.estimate_motion``:
    the MakeHuman body (``load_assets(None)``, the add-on's default) shaped by the saved ``est_shape``,
    its BlazePose correspondence, the Observations from the saved track, the footage's K and fps.

    Args:
        npz_path: a bench-motion ``arrays.npz``.
        settings: a ``solvers.source.motion_estimation.EstimateSettings`` (of the ``solvers`` package as
        imported
            by the caller, or this checkout's); None = the defaults, as the operator uses.

    Returns:
        dict: :data:`SCORE_KEYS` rounded as report.json writes them, then ``fit_s`` (rest body,
        correspondence and estimate, s) and ``fit_fps``.

    Raises:
        SolverInputError: the file is missing or lacks an array (written before rescore existed).
    """
    sv = _solvers()
    errors = _sub(sv, "errors")
    me = _sub(sv, "source.motion_estimation")
    path = Path(npz_path)
    if not path.is_file():
        raise errors.SolverInputError(f"{path} does not exist: pass a bench-motion arrays.npz")
    with np.load(path) as data:
        missing = [k for k in RESCORE_ARRAYS if k not in data.files]
        if missing:
            raise errors.SolverInputError(
                f"{path} lacks {', '.join(missing)}: re-run bench-motion to write them"
            )
        a = {k: data[k] for k in data.files}
    skel = _sub(sv, "body.skeleton")
    model = _sub(sv, "body.makehuman").MakeHumanBody(_sub(sv, "body.assets").load_assets(None))
    t0 = time.perf_counter()
    rest = model.rest(a["est_shape"])
    corr = _sub(sv, "body.landmarks").makehuman_correspondence(model, rest)
    obs = me.Observations(
        keypoints=a["keypoints_2d"], visibility=a["visibility"], world=a["world_landmarks"],
        valid=~a["lost"], fps=float(a["est_fps"]),
    )  # fmt: skip
    est = me.estimate_motion(obs, corr, rest, a["est_k_matrix"], settings or me.EstimateSettings())
    fit_s = time.perf_counter() - t0
    t_world_from_cam = a["T_world_from_cam"]
    est_world = estimate_world(_sub(sv, "body.kinematics"), skel.PARENTS, rest.joints, est, t_world_from_cam)
    raw = raw_world(a["world_landmarks"], a["keypoints_2d"], a["visibility"], a["k_matrix"], t_world_from_cam)
    out = rounded_scores(
        scores(a["true_joints_world"], est_world, raw, a["visibility"], list(skel.JOINT_NAMES))
    )
    out["fit_s"] = round(fit_s, 3)
    out["fit_fps"] = round(obs.n_frames / fit_s, 3)
    return out


def main(argv=None):
    """``python bench/bench_motion_scores.py DIR/arrays.npz``: :func:`rescore` (defaults), JSON on stdout."""
    import argparse

    parser = argparse.ArgumentParser(description="Re-run the motion estimate on a bench-motion arrays.npz")
    parser.add_argument("arrays", type=Path, help="bench-motion DIR/arrays.npz")
    args = parser.parse_args(argv)
    errors = _sub(_solvers(), "errors")
    return _COMMON["print_report"](lambda: rescore(args.arrays), errors, "bench_motion_scores")


if __name__ == "__main__":
    sys.exit(main())
