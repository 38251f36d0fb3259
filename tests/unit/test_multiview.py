"""Multi-view geometry: Qualisys calibration parsing, robust DLT triangulation, PA-MPJPE."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.errors import ModelFileError, SolverInputError
from solvers.target import multiview as mv
from tests.helpers.rigs import camera_rig

SHARED_CALIB = (
    Path(__file__).resolve().parents[3]
    / "shared"
    / "data"
    / "video"
    / "pose2sim_single_person"
    / "Calib.qca.txt"
)


def _qca_xml(cams: tuple[mv.CameraCalibration, ...]) -> str:
    """The cameras written in the layout of Pose2Sim's Calib.qca.txt."""
    out = [
        "<?xml version='1.0' encoding='ASCII'?>",
        '<calibration created="test" source="synthetic" type="regular">',
        '  <results min-max-diff="0." std-dev="0."/>',
        "  <cameras>",
    ]
    for c in cams:
        m = mv.R_CV_FROM_QUALISYS @ c.R_cam_from_world  # rows: Qualisys camera axes in the world
        x, y, z = c.centre_world
        rot = " ".join(f'r{i + 1}{j + 1}="{m[i, j]!r}"' for i in range(3) for j in range(3))
        k, d, s = c.k_matrix, c.distortion, mv.QUALISYS_SUBPIXELS
        w, h = c.image_size
        out += [
            f'    <camera active="1" avg-residual="0.4" model="none" serial="{c.name}" viewrotation="0">',
            f'      <fov_marker bottom="{h - 1}" left="0" right="{w - 1}" top="0"/>',
            f'      <fov_video bottom="{h - 1}" left="0" right="{w - 1}" top="0"/>',
            f'      <transform {rot} x="{x!r}" y="{y!r}" z="{z!r}"/>',
            f'      <intrinsic centerPointU="{k[0, 2] * s!r}" centerPointV="{k[1, 2] * s!r}" '
            f'focalLengthU="{k[0, 0] * s!r}" focalLengthV="{k[1, 1] * s!r}" focallength="9.3" '
            f'radialDistortion1="{d[0]!r}" radialDistortion2="{d[1]!r}" radialDistortion3="{d[4]!r}" '
            f'sensorMaxU="69568" sensorMaxV="122816" sensorMinU="0" sensorMinV="0" skew="0.000000" '
            f'tangentalDistortion1="{d[2]!r}" tangentalDistortion2="{d[3]!r}"/>',
            "    </camera>",
        ]
    out += ["  </cameras>", "</calibration>", ""]
    return "\n".join(out)


def test_parse_qca_known_answer(tmp_path: Path) -> None:
    cams = camera_rig()
    path = tmp_path / "Calib.qca.txt"
    path.write_text(_qca_xml(cams), encoding="ascii")
    for source in (path, path.read_text()):
        got = mv.parse_qca(source)
        assert [c.name for c in got] == [c.name for c in cams]
        for a, b in zip(got, cams, strict=True):
            assert a.image_size == (1088, 1920)
            np.testing.assert_allclose(a.k_matrix, b.k_matrix, atol=1e-9)
            np.testing.assert_allclose(a.distortion, b.distortion, atol=1e-12)
            np.testing.assert_allclose(a.R_cam_from_world, b.R_cam_from_world, atol=1e-12)
            np.testing.assert_allclose(a.centre_world, b.centre_world, atol=1e-6)
            # The rig's target is in front of every camera, on its optical axis.
            q = a.to_camera([0.0, 0.0, 900.0])
            assert q[2] > 0
            np.testing.assert_allclose(q[:2], 0.0, atol=1e-6)


def test_parse_qca_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="cannot read"):
        mv.parse_qca(tmp_path / "missing.qca.txt")
    with pytest.raises(ModelFileError, match="not valid XML"):
        mv.parse_qca("<calibration><cameras>")
    with pytest.raises(ModelFileError, match="no active"):
        mv.parse_qca("<calibration><cameras/></calibration>")
    text = _qca_xml(camera_rig(1)).replace('focalLengthU="', 'focalLengthX="')
    with pytest.raises(ModelFileError, match="focalLengthU"):
        mv.parse_qca(text)


def test_undistort_round_trip() -> None:
    cam = camera_rig(1)[0]
    rng = np.random.default_rng(1)
    pts = rng.uniform([-600, -600, 500], [600, 600, 1900], size=(200, 3))
    uv = mv.project_points(cam, pts)
    ideal = mv.project_points(cam, pts, with_distortion=False)
    assert np.max(np.abs(uv - ideal)) > 1.0  # the distortion matters at these radii
    np.testing.assert_allclose(mv.undistort_pixels(cam, uv), ideal, atol=1e-6)


def _observe(cams: tuple[mv.CameraCalibration, ...], pts: np.ndarray) -> np.ndarray:
    return np.stack([mv.project_points(c, pts) for c in cams], axis=-2)


def test_triangulate_dlt_exact() -> None:
    cams = camera_rig()
    rng = np.random.default_rng(2)
    pts = rng.uniform([-500, -500, 0], [500, 500, 1800], size=(7, 5, 3))
    uv = np.stack([mv.project_points(c, pts, with_distortion=False) for c in cams], axis=-2)
    pm = np.stack([c.projection for c in cams])
    np.testing.assert_allclose(mv.triangulate_dlt(pm, uv), pts, atol=1e-6)
    w = np.zeros((7, 5, 4))
    w[..., :2] = 1.0
    np.testing.assert_allclose(mv.triangulate_dlt(pm, uv, w), pts, atol=1e-6)
    w[0, 0, 1] = 0.0  # one view left: no point
    assert np.isnan(mv.triangulate_dlt(pm, uv, w)[0, 0]).all()
    with pytest.raises(SolverInputError):
        mv.triangulate_dlt(pm, uv[..., :3, :])


def test_triangulate_robust_noise_and_outlier_view() -> None:
    cams = camera_rig()
    rng = np.random.default_rng(3)
    pts = rng.uniform([-500, -500, 0], [500, 500, 1800], size=(20, 12, 3))
    uv = _observe(cams, pts)
    vis = np.ones((*pts.shape[:2], 4))
    exact = mv.triangulate_robust(cams, uv, vis)
    np.testing.assert_allclose(exact.points, pts, atol=1e-5)
    assert exact.inliers.all()
    np.testing.assert_allclose(exact.view_rms_px(), 0.0, atol=1e-5)

    noisy_uv = uv + rng.normal(0.0, 1.0, uv.shape)
    noisy = mv.triangulate_robust(cams, noisy_uv, vis)
    err = np.linalg.norm(noisy.points - pts, axis=-1)
    assert np.median(err) < 3.0 and err.max() < 12.0  # mm, 1 px ≈ 2 mm at 3.5 m
    assert np.all(noisy.view_rms_px() < 1.5)

    bad = noisy_uv.copy()
    bad[:, :, 2] += rng.choice([-1, 1], size=(20, 12, 1)) * rng.uniform(80, 300, size=(20, 12, 1))
    robust = mv.triangulate_robust(cams, bad, vis)
    assert not robust.inliers[..., 2].any()
    assert robust.inliers[..., [0, 1, 3]].all()
    err = np.linalg.norm(robust.points - pts, axis=-1)
    assert np.median(err) < 4.0 and err.max() < 15.0
    plain = mv.triangulate_dlt(
        np.stack([c.projection for c in cams]),
        np.stack([mv.undistort_pixels(c, bad[:, :, v]) for v, c in enumerate(cams)], 2),
    )
    assert np.median(np.linalg.norm(plain - pts, axis=-1)) > 20.0  # the outlier view does hurt plain DLT

    # Visibility weights: an unseen view is not used; a point seen once is not triangulated.
    vis2 = vis.copy()
    vis2[:, :, 2] = 0.0
    masked = mv.triangulate_robust(cams, bad, vis2)
    assert not masked.inliers[..., 2].any() and np.isnan(masked.reprojection_px[..., 2]).all()
    vis2[0, 0, :3] = 0.0
    assert not mv.triangulate_robust(cams, bad, vis2).valid[0, 0]
    with pytest.raises(SolverInputError):
        mv.triangulate_robust(cams, bad, vis[..., :3])


def test_procrustes_and_pa_mpjpe_known_answers() -> None:
    rng = np.random.default_rng(4)
    src = rng.normal(size=(12, 3))
    r = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    dst = 1.7 * src @ r.T + [100.0, -50.0, 3.0]
    sim = mv.procrustes(src, dst)
    np.testing.assert_allclose(sim.R, r, atol=1e-10)
    assert sim.scale == pytest.approx(1.7)
    np.testing.assert_allclose(sim.apply(src), dst, atol=1e-9)
    assert mv.procrustes(src, src @ r.T, with_scale=False).scale == 1.0
    np.testing.assert_allclose(mv.pa_mpjpe(src[None], dst[None]), [0.0], atol=1e-9)

    # A square in z = 0 against the same square bent into a saddle (z = ±d): by symmetry the best
    # rotation is the identity, the scale 8 / (8 + 4 d²), each point off by sqrt(2 (s-1)² + s² d²).
    d = 0.3
    ref = np.array([[1.0, 1, 0], [1, -1, 0], [-1, -1, 0], [-1, 1, 0]])
    pred = ref + np.array([[0, 0, d], [0, 0, -d], [0, 0, d], [0, 0, -d]])
    s = 8 / (8 + 4 * d * d)
    want = np.sqrt(2 * (s - 1) ** 2 + s * s * d * d)
    np.testing.assert_allclose(mv.pa_mpjpe(pred[None], ref[None]), [want], rtol=1e-12)
    assert mv.procrustes(pred, ref).R == pytest.approx(np.eye(3))

    # Root-aligned MPJPE: a translation is free, one joint moved by 12 over 4 joints costs 3.
    moved = ref + 5.0
    moved[1] += [0.0, 12.0, 0.0]
    root = [0, 2]  # the root is not moved
    np.testing.assert_allclose(mv.mpjpe_root_aligned(moved[None], ref[None], root), [3.0])
    nan = pred.copy()
    nan[0] = np.nan
    assert np.isfinite(mv.pa_mpjpe(nan[None], ref[None])[0])  # 3 joints left: still aligned
    nan[1] = np.nan
    assert np.isnan(mv.pa_mpjpe(nan[None], ref[None])[0])  # 2 joints: undetermined
    with pytest.raises(SolverInputError):
        mv.pa_mpjpe(pred, ref)


@pytest.mark.skipif(not SHARED_CALIB.is_file(), reason=f"real calibration not present at {SHARED_CALIB}")
def test_parse_real_pose2sim_calibration() -> None:
    cams = mv.parse_qca(SHARED_CALIB)
    assert [c.name for c in cams] == ["cam01", "cam02", "cam03", "cam04"]
    for c in cams:
        assert c.image_size == (1088, 1920)
        assert (
            1650 < c.k_matrix[0, 0] < 1700 and 500 < c.k_matrix[0, 2] < 560 and 930 < c.k_matrix[1, 2] < 980
        )
        np.testing.assert_allclose(c.R_cam_from_world @ c.R_cam_from_world.T, np.eye(3), atol=1e-6)
        assert np.linalg.det(c.R_cam_from_world) == pytest.approx(1.0, abs=1e-6)
        # The treadmill (near the world origin, ~1 m up) is in front of every camera, inside the image.
        assert c.to_camera([0.0, 0.0, 1000.0])[2] > 1000.0
        u, v = mv.project_points(c, [0.0, 0.0, 1000.0])
        assert 0 < u < c.image_size[0] and 0 < v < c.image_size[1]
    # World Z is up: every camera's image "down" (+y) points down in the world.
    assert all(c.R_cam_from_world[1, 2] < -0.5 for c in cams)
