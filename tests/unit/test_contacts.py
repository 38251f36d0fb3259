"""Contact detection (solvers.retarget.contacts): known-answer gait, hysteresis, presets, readers, scores.

The real-data tests (OpenSim gait2354 markers and force plates in ``../shared``) skip when it is absent.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from solvers.body.skeleton import joint_index
from solvers.errors import SolverInputError
from solvers.io import opensim
from solvers.retarget import contacts as ct
from solvers.retarget import support

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "contact" / "opensim_gait2354"
BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_contacts.py"
FPS = 30.0
#: Right foot stance every 30 frames for 18 frames; the left foot half a cycle later.
PERIOD, STANCE = 30, 18


def gait(n=120, fps=FPS, noise=0.003, seed=0, belt=0.0, period=PERIOD, stance=STANCE):
    """(F, 4, 3) Y-up points [right heel, right toe, left heel, left toe] and (F, 2) true stance.

    Each foot stands still during its stance, then swings forward at constant speed (a sharp start and
    end, so the true boundaries are known to the frame) with a 12 cm sine bump. ``belt`` (m/s, along x)
    moves everything as on a treadmill: the planted feet then move at ``belt``.
    """
    rng = np.random.default_rng(seed)
    step = 1.2 * period / fps  # each foot advances this far per cycle (1.2 m/s walking)
    pts = np.zeros((n, 4, 3))
    truth = np.zeros((n, 2), dtype=bool)
    for foot, (offset, side) in enumerate(((0, 0.1), (period // 2, -0.1))):
        x, lift = np.zeros(n), np.zeros(n)
        for f in range(n):
            c, ph = divmod(f - offset + period, period)  # cycle index, phase (stance first)
            if ph < stance:
                truth[f, foot] = True
                x[f] = c * step
            else:
                tau = (ph - stance + 1) / (period - stance + 1)
                x[f] = (c + tau) * step
                lift[f] = 0.12 * np.sin(np.pi * tau)
        pts[:, 2 * foot] = np.stack([x, 0.07 + lift, np.full(n, side)], axis=1)
        pts[:, 2 * foot + 1] = np.stack([x + 0.2, 0.03 + lift, np.full(n, side)], axis=1)
    pts[:, :, 0] += belt * np.arange(n)[:, None] / fps
    return pts + rng.normal(0.0, noise, pts.shape), truth


def assert_intervals_close(found, expected, tol=1):
    assert len(found) == len(expected), (found, expected)
    for (s, e), (s0, e0) in zip(found, expected, strict=True):
        assert abs(s - s0) <= tol and abs(e - e0) <= tol, (found, expected)


def smpl_joints(points, hand_still=(40, 69), n=None):
    """(F, 24, 3) SMPL joints: feet from ``points``, the right hand still over ``hand_still``."""
    n = points.shape[0] if n is None else n
    j = np.zeros((n, 24, 3))
    j[:, :, 1] = 1.0
    for k, name in enumerate(("right_ankle", "right_foot", "left_ankle", "left_foot")):
        j[:, joint_index(name)] = points[:, k]
    t = np.arange(n) / FPS
    j[:, joint_index("left_hand")] = np.stack([np.sin(3 * t), 1.0 + 0.2 * np.cos(3 * t), 0 * t], 1)
    right = np.stack([0.5 * t, np.full(n, 0.9), np.full(n, -0.3)], 1)  # moves at 0.5 m/s …
    s, e = hand_still
    right[s : e + 1] = right[s]  # … except here
    right[e + 1 :] -= right[e + 1] - right[s]
    j[:, joint_index("right_hand")] = right + np.random.default_rng(1).normal(0, 0.001, right.shape)
    return j


# ------------------------------------------------------------------------------- known-answer detection


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_synthetic_gait_stance_recovered_within_one_frame(seed):
    pts, truth = gait(seed=seed)
    found = ct.detect_point_contacts(pts, FPS)
    for k in range(4):
        assert_intervals_close(found.intervals[k], ct.mask_to_intervals(truth[:, k // 2]))
    assert found.floor_height_m == pytest.approx(0.03, abs=0.01)
    assert found.standing_height_m == pytest.approx([0.04, 0.0, 0.04, 0.0], abs=0.01)
    assert np.array_equal(found.ground_velocity_mps, np.zeros(3))


def test_treadmill_belt_velocity_is_estimated():
    pts, truth = gait(belt=-1.2)
    v = ct.estimate_ground_velocity(pts, FPS)
    assert v == pytest.approx([-1.2, 0.0, 0.0], abs=0.05)
    found = ct.detect_point_contacts(pts, FPS, ground_velocity="estimate")
    for k in range(4):
        assert_intervals_close(found.intervals[k], ct.mask_to_intervals(truth[:, k // 2]))
    fixed = ct.detect_point_contacts(pts, FPS)  # a fixed floor: the planted feet move at 1.2 m/s
    assert not fixed.mask.any()
    given = ct.detect_point_contacts(pts, FPS, ground_velocity=(-1.2, 0.0, 0.0))
    assert given.intervals == found.intervals


def test_z_up_gives_the_same_intervals():
    pts, _ = gait()
    z_up = np.stack([pts[..., 0], -pts[..., 2], pts[..., 1]], axis=-1)  # Blender world from body
    a = ct.detect_point_contacts(pts, FPS, up="y")
    b = ct.detect_point_contacts(z_up, FPS, up="z")
    assert a.intervals == b.intervals
    assert a.floor_height_m == pytest.approx(b.floor_height_m)


def _hover(heights):
    """(F, 1, 3) a still point at the given heights."""
    h = np.asarray(heights, dtype=float)
    return np.stack([np.zeros_like(h), h, np.zeros_like(h)], axis=1)[:, None]


HEIGHT_ONLY = ct.ContactThresholds(
    height_on_m=0.05,
    height_off_m=0.08,
    speed_on_mps=None,
    speed_off_mps=None,
    min_frames=1,
    max_gap_frames=0,
)


def test_hysteresis_prevents_chatter():
    chatter = np.where(np.arange(40) % 2 == 0, 0.04, 0.06)  # around the on threshold, below the off one
    pts = _hover(np.concatenate([np.full(10, 0.2), chatter, np.full(10, 0.2)]))
    kw = {"floor_height": 0.0, "standing_height": 0.0}
    with_h = ct.detect_point_contacts(pts, FPS, thresholds=HEIGHT_ONLY, **kw)
    assert with_h.intervals == (((10, 49),),)
    no_h = ct.ContactThresholds(0.05, 0.05, None, None, min_frames=1, max_gap_frames=0)
    without = ct.detect_point_contacts(pts, FPS, thresholds=no_h, **kw)
    assert len(without.intervals[0]) == 20


def test_speed_hysteresis_keeps_a_slowly_creeping_foot():
    # A planted foot creeping at 0.7 m/s (between on 0.5 and off 1.0) after a still start stays planted.
    x = np.concatenate([np.zeros(10), 0.7 / FPS * np.arange(1, 31)])
    pts = np.stack([x, np.full(40, 0.03), np.zeros(40)], axis=1)[:, None]
    found = ct.detect_point_contacts(pts, FPS, floor_height=0.0, standing_height=0.03)
    assert found.intervals == (((0, 39),),)
    creeping_only = ct.detect_point_contacts(pts[10:], FPS, floor_height=0.0, standing_height=0.03)
    assert creeping_only.intervals == ((),)


def test_minimum_duration_drops_blips_and_short_gaps_are_filled():
    heights = np.full(60, 0.2)
    heights[5:7] = 0.0  # a 2-frame blip
    heights[20:31] = 0.0
    heights[33:45] = 0.0  # after a 2-frame break
    pts, kw = _hover(heights), {"floor_height": 0.0, "standing_height": 0.0}
    th = ct.ContactThresholds(0.05, 0.08, None, None, min_frames=3, max_gap_frames=2)
    assert ct.detect_point_contacts(pts, FPS, thresholds=th, **kw).intervals == (((20, 44),),)
    th1 = ct.ContactThresholds(0.05, 0.08, None, None, min_frames=1, max_gap_frames=1)
    assert ct.detect_point_contacts(pts, FPS, thresholds=th1, **kw).intervals == (
        ((5, 6), (20, 30), (33, 44)),
    )


# ------------------------------------------------------------------------------------- SMPL presets


FEET = [joint_index(n) for n in ct.FOOT_JOINTS]
LEFT_FEET = [joint_index("left_ankle"), joint_index("left_foot")]


def _by_joint(contacts, kind=None):
    out = {}
    for c in contacts:
        if kind is None or c.kind == kind:
            out.setdefault(c.joint, []).append((c.start, c.end))
    return out


def test_auto_mode_plants_feet_and_fixes_the_still_hand():
    pts, truth = gait()
    joints = smpl_joints(pts)
    contacts = ct.detect_contacts(joints, FPS)
    assert [(c.start, c.joint) for c in contacts] == sorted((c.start, c.joint) for c in contacts)
    floor = _by_joint(contacts, "floor")
    assert sorted(floor) == sorted(FEET)
    for k, name in enumerate(("right_ankle", "right_foot", "left_ankle", "left_foot")):
        assert_intervals_close(floor[joint_index(name)], ct.mask_to_intervals(truth[:, k // 2]))
    fixed = _by_joint(contacts, "fixed")
    assert list(fixed) == [joint_index("right_hand")]
    assert_intervals_close(fixed[joint_index("right_hand")], [(40, 69)], tol=2)
    for c in contacts:
        assert c.position.shape == (3,) and not c.position.flags.writeable
        # Known answer: the feet stand still and the hand is held through every frame of their contacts,
        # so each frame meets the start conditions itself (none is held by hysteresis): weight 1.
        assert c.weight == 1.0 and c.n_frames == c.end - c.start + 1
        assert c.position == pytest.approx(joints[c.start : c.end + 1, c.joint].mean(axis=0))
    mask = ct.contact_mask(contacts, joints.shape[0])
    assert mask.shape == (joints.shape[0], 24) and mask[50, joint_index("right_hand")]
    assert not ct.detect_contacts(joints, FPS, hands=False, mode="never")
    far = ct.detect_contacts(joints, FPS, mode="never", hand_surface_height=0.2)
    assert not far  # the still hand is 0.7 m above that surface
    near = ct.detect_contacts(joints, FPS, mode="never", hand_surface_height=0.88)
    assert _by_joint(near) == _by_joint(contacts, "fixed")


def test_always_mode_plants_a_sliding_foot_auto_does_not():
    pts, _ = gait()
    n = pts.shape[0]
    pts[:, 2:, 0] = 1.5 * np.arange(n)[:, None] / FPS + np.array([0.0, 0.2])  # left foot skates
    pts[:, 2:, 1] = np.array([0.07, 0.03])
    joints = smpl_joints(pts)
    auto = _by_joint(ct.detect_contacts(joints, FPS, hands=False), "floor")
    assert not set(auto) & set(LEFT_FEET)
    always = _by_joint(ct.detect_contacts(joints, FPS, hands=False, mode="always"), "floor")
    for j in LEFT_FEET:
        assert always[j] == [(0, n - 1)]
    assert set(always) == set(FEET)


def test_never_and_grounding_modes():
    pts, _ = gait()
    joints = smpl_joints(pts)
    never = ct.detect_contacts(joints, FPS, mode="never")
    assert {c.kind for c in never} == {"fixed"}
    ground = [
        c for c in ct.detect_contacts(joints, FPS, mode="grounding", floor_height=0.0) if c.kind == "ground"
    ]
    assert sorted(c.joint for c in ground) == sorted(FEET)
    n = joints.shape[0]
    for c in ground:
        assert (c.start, c.end, c.weight) == (0, n - 1, 1.0)
        lowest = 0.07 if c.joint in (joint_index("left_ankle"), joint_index("right_ankle")) else 0.03
        assert c.position[1] == pytest.approx(lowest, abs=0.01)  # floor 0 + the joint's standing height
    # In Z-up the bound is on z.
    z_up = np.stack([joints[..., 0], -joints[..., 2], joints[..., 1]], axis=-1)
    gz = [
        c
        for c in ct.detect_contacts(z_up, FPS, mode="grounding", up="z", floor_height=0.0)
        if c.kind == "ground"
    ]
    assert sorted(c.position[2] for c in gz) == pytest.approx(sorted(c.position[1] for c in ground))


def test_estimated_floor_is_a_low_percentile_of_the_feet():
    pts, _ = gait(noise=0.0)
    assert ct.estimate_floor_height(pts) == pytest.approx(0.03)
    assert ct.estimate_floor_height(pts + np.array([0.0, 0.5, 0.0])) == pytest.approx(0.53)


# ------------------------------------------------------------------------------------------- scores


def test_contact_scores_tolerance_and_pooling():
    truth = np.zeros((50, 2), dtype=bool)
    truth[10:20, 0] = truth[30:40, 1] = True
    shifted = np.roll(truth, 2, axis=0)
    s2 = ct.contact_scores(shifted, truth, 2)
    assert (s2.f1, s2.precision, s2.recall) == (1.0, 1.0, 1.0)
    s0 = ct.contact_scores(shifted, truth, 0)
    assert s0.precision == pytest.approx(0.8) and s0.recall == pytest.approx(0.8)
    assert s0.per_column[0].matched_predicted_frames == 8 and s0.pooled.predicted_frames == 20
    pred = truth.copy()
    pred[:, 1] = False  # miss the second foot
    s = ct.contact_scores(pred, truth)
    assert s.per_column[1].precision == 1.0 and s.per_column[1].recall == 0.0 and s.per_column[1].f1 == 0.0
    assert s.precision == 1.0 and s.recall == pytest.approx(0.5) and s.f1 == pytest.approx(2 / 3)
    spurious = truth.copy()
    spurious[45:50, 0] = True  # 5 frames far from any true contact
    assert ct.contact_scores(spurious, truth).per_column[0].precision == pytest.approx(10 / 15)
    assert ct.contact_scores(truth[:, 0], truth[:, 0]).f1 == 1.0  # 1-D masks
    with pytest.raises(SolverInputError, match="same"):
        ct.contact_scores(truth, truth[:, 0])
    with pytest.raises(SolverInputError, match="tolerance"):
        ct.contact_scores(truth, truth, -1)


def test_mask_interval_round_trip():
    m = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], dtype=bool)
    iv = ct.mask_to_intervals(m)
    assert iv == ((0, 1), (4, 4), (6, 8))
    assert np.array_equal(ct.intervals_to_mask(iv, m.size), m)


# ------------------------------------------------------------------------------------------ readers


def write_trc(path, names, xyz_mm, fps, *, units="mm", blank_line=True):
    n, m = xyz_mm.shape[:2]
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{fps:.2f}\t{fps:.2f}\t{n}\t{m}\t{units}\t{fps:.2f}\t1\t{n}",
        "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in names),
        "\t\t" + "".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}\t" for i in range(m)),
    ]
    if blank_line:
        lines.append("")
    for f in range(n):
        vals = ["" if np.isnan(v) else f"{v:.6f}" for v in xyz_mm[f].ravel()]
        lines.append(f"{f + 1}\t{f / fps:.6f}\t" + "\t".join(vals) + "\t")
    path.write_text("\n".join(lines) + "\n")
    return path


def write_mot(path, columns, data):
    head = [
        path.name,
        "version=1",
        f"nRows={len(data)}",
        f"nColumns={len(columns)}",
        "inDegrees=yes",
        "endheader",
    ]
    rows = ["\t".join(f"{v:.7g}" for v in row) for row in data]
    path.write_text("\n".join([*head, "\t".join(columns), *rows]) + "\n")
    return path


def test_read_trc_tiny_file(tmp_path):
    xyz = np.arange(18, dtype=float).reshape(3, 2, 3) * 100.0
    xyz[1, 1] = np.nan  # marker B missing in frame 2
    p = write_trc(tmp_path / "tiny.trc", ["A", "B"], xyz, 100.0)
    tr = opensim.read_trc(p)
    assert tr.names == ("A", "B") and tr.fps == 100.0
    assert tr.positions_m.shape == (3, 2, 3)
    assert tr.positions_m[2, 0] == pytest.approx(xyz[2, 0] / 1000)
    assert np.isnan(tr.positions_m[1, 1]).all() and not np.isnan(tr.positions_m[1, 0]).any()
    assert tr.times_s == pytest.approx([0.0, 0.01, 0.02])
    assert tr.marker_index("b") == 1
    with pytest.raises(SolverInputError, match="available: A, B"):
        tr.marker_index("C")
    in_m = opensim.read_trc(
        write_trc(tmp_path / "m.trc", ["A", "B"], xyz / 1000, 100.0, units="m", blank_line=False)
    )
    assert np.allclose(in_m.positions_m, tr.positions_m, equal_nan=True)


def test_read_mot_tiny_file(tmp_path):
    data = np.array([[0.0, 1.0, 2.0], [0.1, 3.0, 4.0]])
    table = opensim.read_mot(write_mot(tmp_path / "f.mot", ["time", "fy", "1_fy"], data))
    assert table.columns == ("time", "fy", "1_fy") and table.header["inDegrees"] == "yes"
    assert np.array_equal(table.data, data)
    assert np.array_equal(table.column("1_FY"), [2.0, 4.0])
    with pytest.raises(SolverInputError, match="available: time, fy, 1_fy"):
        table.column("fz")


TRC_HEAD = "PathFileType\t4\nDataRate\tNumMarkers\tUnits\n60\t{n}\t{units}\nFrame#\tTime\tA\n\n"


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("a.txt", "x", "expected a .trc"),
        ("a.trc", "hello\n" * 8, "PathFileType"),
        ("a.trc", TRC_HEAD.format(n=1, units="inch") + "1\t0\t1\t2\t3\n", "inch"),
        ("a.trc", TRC_HEAD.format(n=2, units="mm") + "1\t0\t1\t2\t3\n", "2 markers"),
        ("a.trc", TRC_HEAD.format(n=1, units="mm") + "1\t0\tx\t2\t3\n", "non-numeric"),
        ("a.mot", "version=1\nnRows=1\ntime\tfy\n0\t1\n", "endheader"),
        ("a.mot", "endheader\ntime\tfy\n0\t1\t2\n", "2 columns"),
        ("a.mot", "endheader\ntime\tfy\n", "no data rows"),
    ],
)  # fmt: skip
def test_readers_reject_bad_files(tmp_path, name, text, message):
    p = tmp_path / name
    p.write_text(text)
    reader = opensim.read_mot if name.endswith(".mot") else opensim.read_trc
    with pytest.raises(SolverInputError, match=message):
        reader(p)


def test_readers_reject_missing_files(tmp_path):
    with pytest.raises(SolverInputError, match="does not exist"):
        opensim.read_trc(tmp_path / "none.trc")
    with pytest.raises(SolverInputError, match="does not exist"):
        opensim.read_mot(tmp_path / "none.mot")


# --------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"points": np.zeros((10, 3))}, "shape"),
        ({"points": np.zeros((1, 2, 3))}, "at least 2 frames"),
        ({"points": np.full((5, 2, 3), np.nan)}, "NaN"),
        ({"fps": 0.0}, "fps"),
        ({"up": "x"}, "up axis"),
        ({"thresholds": ct.ContactThresholds(height_on_m=0.1, height_off_m=0.05)}, "off threshold"),
        ({"thresholds": ct.ContactThresholds(height_on_m=None)}, "both"),
        ({"thresholds": ct.ContactThresholds(min_frames=0)}, "min_frames"),
        ({"ground_velocity": "belt"}, "estimate"),
        ({"ground_velocity": (1.0, 0.0)}, r"\(3,\)"),
    ],
)
def test_point_detector_rejects_bad_input(kwargs, message):
    args = {"points": gait(n=20)[0], "fps": FPS, **kwargs}
    with pytest.raises(SolverInputError, match=message):
        ct.detect_point_contacts(args.pop("points"), args.pop("fps"), **args)


def test_detect_contacts_rejects_bad_input():
    joints = smpl_joints(gait(n=80)[0])
    with pytest.raises(SolverInputError, match="SMPL-24"):
        ct.detect_contacts(joints[:, :22], FPS)
    with pytest.raises(SolverInputError, match="auto, always, never, grounding"):
        ct.detect_contacts(joints, FPS, mode="sometimes")  # type: ignore[arg-type]
    with pytest.raises(SolverInputError, match="hand_surface_height"):
        ct.detect_contacts(joints, FPS, hand_surface_height=float("nan"))


# ----------------------------------------------------------------------------- bench on synthetic files


def _bench():
    spec = importlib.util.spec_from_file_location("bench_contacts_under_test", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_on_synthetic_files_and_no_overwrite(tmp_path, capsys):
    fps = 60.0
    pts, truth = gait(n=240, fps=fps, period=60, stance=36, belt=-1.0, noise=0.001)
    trc = write_trc(tmp_path / "walk.trc", ["R.Heel", "R.Toe.Tip", "L.Heel", "L.Toe.Tip"], pts * 1000, fps)
    t = np.arange(0, 240 * 10) / 600.0
    force = np.stack([truth[np.minimum(np.round(t * fps).astype(int), 239), k] * 700.0 for k in range(2)], 1)
    mot = write_mot(
        tmp_path / "walk_grf.mot", ["time", "ground_force_vy", "1_ground_force_vy"], np.c_[t, force]
    )
    out = tmp_path / "out"
    bench = _bench()
    args = ["--trc", str(trc), "--grf", str(mot), "--out", str(out)]
    assert bench.main(args) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["frames"] == 240 and report["fps"] == 60.0 and report["duration_s"] == round(239 / 60, 4)
    assert report["ground_velocity_mps"][0] == pytest.approx(-1.0, abs=0.05)
    # Known answer: the synthetic stances start and end sharply (gait()), and the force plate says exactly
    # when: every contact is found, none extra, each boundary to the frame.
    assert report["f1"] == report["precision"] == report["recall"] == report["f1_exact"] == 1.0
    assert report["boundary_error_ms_max_abs"] == 0.0
    assert set(report["per_foot"]) == {"right", "left"}
    assert {"thresholds", "timings"} <= report.keys()
    before = (out / "report.json").read_text()
    capsys.readouterr()
    assert bench.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("doasido: error:") and "--overwrite" in err and err.count("\n") == 1
    assert (out / "report.json").read_text() == before
    assert bench.main([*args, "--overwrite"]) == 0
    capsys.readouterr()
    assert (
        bench.main(["--trc", str(tmp_path / "none.trc"), "--grf", str(mot), "--out", str(tmp_path / "o2")])
        == 2
    )
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "o2").exists()


# ---------------------------------------------------------------------------------------- real data


@pytest.mark.skipif(not REAL.is_dir(), reason=f"real OpenSim gait2354 data not found at {REAL}")
def test_real_opensim_walk_files_and_force_plate_f1():
    tr = opensim.read_trc(REAL / "subject01_walk1.trc")
    assert len(tr.names) == 41 and tr.positions_m.shape == (151, 41, 3) and tr.fps == 60.0
    assert tr.positions_m[:, tr.marker_index("Top.Head"), 1].mean() == pytest.approx(1.77, abs=0.05)  # Y up
    grf = opensim.read_mot(REAL / "subject01_walk1_grf.mot")
    assert grf.data.shape == (1501, 19) and grf.columns[0] == "time"
    truth = np.stack(
        [
            np.interp(tr.times_s, grf.column("time"), grf.column(c)) > 20.0
            for c in ("ground_force_vy", "1_ground_force_vy")
        ],
        axis=1,
    )
    idx = [tr.marker_index(m) for m in ("R.Heel", "R.Toe.Tip", "L.Heel", "L.Toe.Tip")]
    found = ct.detect_point_contacts(tr.positions_m[:, idx], tr.fps, ground_velocity="estimate")
    pred = np.stack([found.mask[:, 0] | found.mask[:, 1], found.mask[:, 2] | found.mask[:, 3]], axis=1)
    assert ct.contact_scores(pred, truth, 2).f1 >= 0.9  # the goal


# ------------------------------------------------------------------------------------------ support levels
def box_then_ground(n=200, fps=FPS, top=1.2, noise=0.01, seed=0):
    """(F, 2, 3) Z-up foot points of a man on a box who jumps down.

    On the box (z = top) for 100 frames, a 20-frame jump, then the ground (z = 0) 1 m further along x;
    Gaussian noise of ``noise`` metres.
    """
    rng = np.random.default_rng(seed)
    p = np.zeros((n, 2, 3))
    p[:100, :, 2] = top
    p[100:120, :, 2] = np.linspace(top, 0.0, 20)[:, None]
    p[100:120, :, 0] = np.linspace(0.0, 1.0, 20)[:, None]
    p[120:, :, 0] = 1.0
    p[:, 1, 1] = 0.2  # the other foot beside it
    return p + rng.normal(0.0, noise, p.shape)


def test_support_levels_find_the_box_and_the_ground():
    lv = support.support_levels(box_then_ground(), FPS, up="z")
    np.testing.assert_allclose([x.height for x in lv], [0.0, 1.2], atol=0.025)  # ground: 5th percentile
    ground, box = lv
    assert ground.frames[130:].all() and not ground.frames[:90].any()
    assert box.frames[:90].all()
    np.testing.assert_allclose(ground.lo, [1.0, 0.0], atol=0.05)
    np.testing.assert_allclose(box.hi, [0.0, 0.2], atol=0.1)  # the jump's first frames are slow


def test_support_levels_subtract_the_sole_offsets_and_merge_one_floor():
    p = box_then_ground(top=0.1)  # a 10 cm step is the same floor within split_m
    p[:, :, 2] += 0.08
    lv = support.support_levels(p, FPS, up="z", sole_offsets=[0.08, 0.08])
    assert len(lv) == 1 and abs(lv[0].height - 0.05) < 0.06 and lv[0].frames.all()


def test_support_levels_reject_bad_input():
    with pytest.raises(SolverInputError):
        support.support_levels(np.zeros((10, 2, 3)), FPS, sole_offsets=[0.0])
    with pytest.raises(SolverInputError):
        support.support_levels(np.zeros((10, 2, 3)), FPS, split_m=0.0)
