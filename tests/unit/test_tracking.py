"""Identity tracker on synthetic candidate poses (no models): crossing, false detections, gaps, pins."""

import math
from dataclasses import replace

import numpy as np
import pytest

from solvers.errors import SolverInputError, TrackingError
from solvers.source.blazepose import Roi
from solvers.source.tracking import (
    Candidate,
    PersonTracker,
    Pin,
    Source,
    StepStatus,
    TrackerParams,
    check_plausible,
    fill_gaps,
    select_target,
)

RNG = np.random.default_rng(7)
TEMPLATE = RNG.uniform(-0.3, 0.3, size=(33, 2)) * np.array([0.6, 1.6])  # body-size units, y down
TEMPLATE[23], TEMPLATE[24] = (-0.08, 0.0), (0.08, 0.0)  # hips: hip centre at the origin
RED = np.eye(8)[0] * 0.9 + 0.1 / 8
BLUE = np.eye(8)[5] * 0.9 + 0.1 / 8


def person(x, y, size=200.0, *, desc=RED, name="A", source=Source.DETECTED, flag=0.99, vis=0.9, rotation=0.0):
    """A synthetic candidate whose hip centre is at (x, y) pixels; its ROI side is ``size``."""
    c, s = math.cos(rotation), math.sin(rotation)
    pts = TEMPLATE @ np.array([[c, s], [-s, c]]) * size + np.array([x, y])
    roi = Roi(x, y, size, rotation, flag)
    return Candidate(pts, np.full(33, vis), flag, roi, roi, source, desc / desc.sum(), payload=name)


def run(tracker, frames, world):
    """Drive the tracker like pose_video does: ROI tracking first, the detector on demand.

    ``world(t, roi)`` returns (tracked candidate or None, detector candidates) for frame t.
    """
    steps = []
    for t in frames:
        roi = tracker.tracking_roi()
        tracked, detections = world(t, roi)
        cands = [] if tracked is None else [tracked]
        if tracker.needs_detection() or not any(tracker.score(c).accepted for c in cands):
            cands += detections
        steps.append(tracker.update(t, cands))
    return steps


def test_two_people_crossing_keeps_identity():
    """A walks right, B walks left through A; the ROI-tracked landmarks jump to B while they overlap."""
    n = 40

    def xa(t):
        return 100.0 + 15.0 * t

    def xb(t):
        return 700.0 - 15.0 * t

    def world(t, roi):
        a = person(xa(t), 300.0, name="A", desc=RED)
        b = person(xb(t), 305.0, name="B", desc=BLUE)
        dets = [b, a]  # the detector prefers B
        if roi is None:
            return None, dets
        overlapping = abs(xa(t) - xb(t)) < 120.0
        nearest = b if overlapping else a  # the landmark model locks onto B while they overlap
        return replace(nearest, source=Source.TRACKED), dets

    tracker = PersonTracker()
    tracker.start(0, person(xa(0), 300.0, name="A"))
    steps = run(tracker, range(1, n), world)
    names = [s.chosen.payload for s in steps if s.chosen is not None]
    assert set(names) == {"A"}
    assert sum(s.chosen is not None for s in steps) >= n - 5  # lost at most while fully overlapped


def test_false_detection_far_away_is_ignored():
    """A high-score, plausible-looking detection across the image never takes the track."""

    def world(t, roi):
        dets = [person(1500.0, 200.0, name="ghost", desc=RED, flag=1.0, vis=1.0)]
        if 10 <= t < 14:  # A hidden: the landmark model says nobody is in the ROI
            return person(400.0 + 2 * t, 500.0, flag=0.1, source=Source.TRACKED), dets
        a = person(400.0 + 2 * t, 500.0, name="A")
        return (None if roi is None else replace(a, source=Source.TRACKED)), [*dets, a]

    tracker = PersonTracker()
    tracker.start(0, person(400.0, 500.0))
    steps = run(tracker, range(1, 30), world)
    assert all(s.chosen is None or s.chosen.payload == "A" for s in steps)
    assert [s.status for s in steps[9:13]] == [StepStatus.LOST] * 4
    assert steps[13].chosen is not None and steps[13].chosen.payload == "A"  # re-acquired by the detector
    assert any("body sizes from the track" in sc.reason for s in steps for sc in s.scores)


def test_sun_flare_candidate_is_rejected_at_start_and_without_continuity():
    flare = person(900.0, 240.0, size=900.0, name="flare", rotation=math.radians(91), vis=0.6, flag=0.8)
    man = person(650.0, 270.0, size=400.0, name="man", vis=0.95)
    assert not check_plausible(flare).ok
    assert "rotated 91 deg" in check_plausible(flare).reason
    assert check_plausible(man).ok
    # a somersault: rotating gradually from the previous frame's ROI is fine
    assert check_plausible(flare, rotation_ref=math.radians(70)).ok
    # the flare is the larger "person", but implausible: the man is chosen
    choice = select_target([(f, [flare, man]) for f in range(5)])
    assert choice.candidate.payload == "man"
    assert choice.n_people == 1


def test_lost_stretch_is_flagged_then_interpolated():
    def true_x(t):
        return 200.0 + 10.0 * t

    def world(t, roi):
        if 10 <= t <= 15:
            return None, []
        a = person(true_x(t), 400.0)
        return (None if roi is None else replace(a, source=Source.TRACKED)), [a]

    tracker = PersonTracker()
    tracker.start(0, person(true_x(0), 400.0))
    steps = run(tracker, range(1, 25), world)
    lost = [s.frame for s in steps if s.status is StepStatus.LOST]
    assert lost == list(range(10, 16))
    assert [s.frames_lost for s in steps if s.status is StepStatus.LOST] == list(range(1, 7))
    assert steps[15].status is StepStatus.DETECTED  # frame 16, back via the detector
    assert steps[16].status is StepStatus.TRACKED

    hips = np.array([[true_x(0), 400.0]] + [s.chosen.hip_centre if s.chosen else [0.0, 0.0] for s in steps])
    observed = np.array([True] + [s.chosen is not None for s in steps])
    filled = fill_gaps(hips, observed)
    assert np.flatnonzero(filled.interpolated).tolist() == list(range(10, 16))
    np.testing.assert_allclose(filled.values[:, 0], [true_x(t) for t in range(25)], atol=1e-9)
    assert not filled.held.any()


def test_search_rois_only_while_lost_and_inside_the_image():
    tracker = PersonTracker(TrackerParams(search_every=3))
    tracker.start(0, person(50.0, 50.0, size=100.0))
    assert tracker.search_rois((640, 480)) == []
    tracker.update(1, [])
    rois = tracker.search_rois((640, 480))
    assert rois and all(0 <= r.cx < 640 and 0 <= r.cy < 480 for r in rois)
    assert (rois[0].cx, rois[0].cy) == (50.0, 50.0)  # nearest first
    tracker.update(2, [])
    assert tracker.search_rois((640, 480)) == []  # off-schedule
    assert tracker.needs_detection()


def test_reach_grows_while_lost():
    tracker = PersonTracker()
    tracker.start(0, person(100.0, 100.0, size=200.0))
    np.testing.assert_allclose(tracker.predicted_hip(), [100.0, 100.0])
    assert tracker.reach() == pytest.approx(1.35 * 200.0)
    tracker.update(1, [])
    assert tracker.reach() == pytest.approx((0.35 + 0.08) * 200.0)
    for t in range(2, 40):
        tracker.update(t, [])
    assert tracker.reach() == pytest.approx(2.0 * 200.0)  # capped


def test_pin_by_point_and_by_box():
    big = person(300.0, 400.0, size=400.0, name="big")
    small = person(900.0, 300.0, size=150.0, name="small")
    frames = [(f, [big, small]) for f in range(8)]
    assert select_target(frames).candidate.payload == "big"  # default: the most persistent large person
    by_point = select_target(frames, pin=Pin(3, point=(905.0, 290.0)))
    assert by_point.candidate.payload == "small" and by_point.frame == 3
    by_box = select_target(frames, pin=Pin(5, box=(850.0, 230.0, 960.0, 370.0)))
    assert by_box.candidate.payload == "small" and by_box.frame == 5
    with pytest.raises(TrackingError, match="no person found at the pinned point"):
        select_target(frames, pin=Pin(3, point=(1800.0, 50.0)))
    with pytest.raises(SolverInputError, match="exactly one"):
        Pin(0)


def test_most_persistent_beats_a_larger_passer_by():
    frames = []
    for f in range(10):
        cands = [person(300.0, 400.0, size=200.0, name="stays")]
        if f in (4, 5):
            cands.append(person(900.0, 400.0, size=300.0, name="passes", desc=BLUE))
        frames.append((f, cands))
    choice = select_target(frames)
    assert choice.candidate.payload == "stays"
    assert choice.persistence == 1.0 and choice.n_people == 2


def test_nobody_and_bad_input_raise_tracking_errors():
    with pytest.raises(TrackingError, match="no person found in any of 3 frames"):
        select_target([(0, []), (1, []), (2, [person(1.0, 1.0, flag=0.1)])])
    with pytest.raises(TrackingError, match="no person found in any of 4 frames"):
        fill_gaps(np.zeros((4, 2)), np.zeros(4, dtype=bool))
    with pytest.raises(TrackingError, match="call start"):
        PersonTracker().tracking_roi()


def test_fill_gaps_holds_the_ends():
    v = np.array([0.0, 0.0, 2.0, 0.0, 4.0, 0.0])
    obs = np.array([False, False, True, False, True, False])
    filled = fill_gaps(v, obs)
    np.testing.assert_allclose(filled.values, [2.0, 2.0, 2.0, 3.0, 4.0, 4.0])
    assert filled.interpolated.tolist() == [False, False, False, True, False, False]
    assert filled.held.tolist() == [True, True, False, False, False, True]


def test_tracker_is_deterministic():
    def world(t, roi):
        a = person(100.0 + 7 * t, 200.0 + 3 * t)
        b = person(600.0 - 7 * t, 210.0, desc=BLUE, name="B")
        return (None if roi is None else replace(a, source=Source.TRACKED)), [b, a]

    results = []
    for _ in range(2):
        tracker = PersonTracker()
        tracker.start(0, person(100.0, 200.0))
        results.append(
            [
                (s.status, None if s.chosen is None else s.chosen.payload)
                for s in run(tracker, range(1, 30), world)
            ]
        )
    assert results[0] == results[1]


# ----------------------------------------------------------------------- pins from the command line (#12)
def test_parse_pin_reads_points_and_boxes_with_frames_from_one():
    from solvers.source.tracking import describe_pin, parse_pin

    p = parse_pin("640,360")
    assert p == Pin(0, point=(640.0, 360.0)) and describe_pin(p) == "point 640,360 in frame 1"
    b = parse_pin(" 10,20,300.5,700@5 ", box=True)
    assert b == Pin(4, box=(10.0, 20.0, 300.5, 700.0)) and describe_pin(b) == "box 10,20,300,700 in frame 5"


def test_pin_tags_name_cache_files_in_whole_pixels():
    from solvers.source.tracking import pin_tag

    assert pin_tag(None) == "auto"
    assert pin_tag(Pin(0, point=(640.0, 360.0))) == pin_tag((0, 640.4, 359.6)) == "pin-0-640-360"  # UI tuple
    assert pin_tag(Pin(4, box=(10.0, 20.0, 300.5, 700.0))) == "box-4-10-20-300-700"


@pytest.mark.parametrize(
    ("text", "box", "message"),
    [
        ("640", False, r"write X,Y\[@FRAME\]"),
        ("1,2,3,4", False, r"write X,Y\[@FRAME\]"),
        ("a,b", False, r"write X,Y\[@FRAME\]"),
        ("1,2", True, r"write X0,Y0,X1,Y1\[@FRAME\]"),
        ("-5,10", False, "pixels start at 0"),
        ("5,10@0", False, "frame 0 out of range"),
        ("5,10@49", False, "frame 49 out of range; pin the person in frame 1-48"),
        ("5,10@x", False, r"write X,Y\[@FRAME\]"),
        ("50,10,40,90", True, "X0 < X1 and Y0 < Y1"),
        ("nan,10", False, r"write X,Y\[@FRAME\]"),
    ],
)
def test_parse_pin_refuses_bad_text_with_the_format(text, box, message):
    from solvers.source.tracking import parse_pin

    with pytest.raises(SolverInputError, match=message):
        parse_pin(text, box=box, max_frame=48)


def test_check_pin_refuses_a_pin_outside_the_video():
    from solvers.source.tracking import check_pin

    check_pin(Pin(0, point=(319.0, 239.0)), 320, 240, 24)
    check_pin(Pin(3, box=(300.0, 200.0, 400.0, 300.0)), 320, 240, 24)  # a box may run past the edge
    with pytest.raises(SolverInputError, match="outside the 320x240 video"):
        check_pin(Pin(0, point=(640.0, 100.0)), 320, 240, 24)
    with pytest.raises(SolverInputError, match="outside the 320x240 video"):
        check_pin(Pin(0, box=(330.0, 10.0, 400.0, 100.0)), 320, 240, 24)
    with pytest.raises(SolverInputError, match="past the video's 24 frames"):
        check_pin(Pin(30, point=(10.0, 10.0)), 320, 240, 24)
