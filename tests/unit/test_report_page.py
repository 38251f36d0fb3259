"""The report to look at (issue #16): per-frame record, overlay frames, thumbnails, the HTML page."""

import base64
import re

import numpy as np
import pytest

from tests.helpers.reports import synthetic_report

cv2 = pytest.importorskip("cv2")
pytest.importorskip("matplotlib")


# ------------------------------------------------------------------------------------------ records
def test_per_frame_record_known_answers():
    from solvers.errors import SolverInputError
    from solvers.pipeline.report import per_frame_record

    limbs = np.array([[np.nan, np.nan], [10.04, 50.06], [-0.0, 3.0]])
    rec = per_frame_record(
        [0.5, 0.25], [33, 1, 0], [False, True, True], [True, False, False], limbs, ["a", "b"]
    )
    assert rec["scene_frames"] == [1, 2, 3]
    assert rec["limb_deg"] == {"a": [None, 10.0, 0.0], "b": [None, 50.1, 3.0]}
    assert rec["limb_max_deg"] == [None, 50.1, 3.0]
    assert rec["missing_keypoints"] == [33, 1, 0] and rec["ssim_consecutive"] == [0.5, 0.25]
    assert rec["output_found"] == [False, True, True] and rec["source_lost"] == [True, False, False]
    assert str(rec["limb_deg"]["a"][2]) == "0.0"  # -0.0 rounds to a plain 0.0 in JSON
    with pytest.raises(SolverInputError, match="disagree"):
        per_frame_record([0.5], [33, 1, 0], [False, True, True], [True, False, False], limbs, ["a", "b"])


def test_joint_heights_record_rounds_to_mm_and_keeps_gaps():
    from solvers.pipeline.report import joint_heights_record

    rec = joint_heights_record([[0.12345], [np.nan]], [[0.2], [0.3]], ["left_ankle"])
    assert rec == {"left_ankle": {"solved": [0.123, None], "naive": [0.2, 0.3]}}
    assert joint_heights_record([[0.1]], None, ["x"]) == {"x": {"solved": [0.1]}}


def test_report_files_are_named_after_the_report():
    from solvers.pipeline.report import report_files

    f = report_files("/a/shot 1_report.json")
    assert (str(f.html), str(f.overlay)) == ("/a/shot 1_report.html", "/a/shot 1_report_overlay.mp4")


# ------------------------------------------------------------------------------------------ overlay
def test_frame_marks_name_the_lost_frames_and_the_limbs_off():
    from solvers.pipeline.overlay import frame_marks
    from solvers.quality.limbs import LIMB_NAMES

    deg = np.full((3, 8), 10.0)
    deg[1, 3], deg[1, 6] = 80.0, 50.0
    deg[2] = np.nan
    marks = frame_marks(deg, [False, False, True], [True, True, False])
    assert not marks[0].marked and marks[0].text() == ""
    assert marks[1].limbs_off == ((LIMB_NAMES[3], 80.0), (LIMB_NAMES[6], 50.0))
    assert marks[1].text() == f"{LIMB_NAMES[3]} 80 deg off, {LIMB_NAMES[6]} 50 deg off"
    assert marks[2].marked and marks[2].text() == "source person lost; nobody found in the output"


def test_overlay_frame_puts_the_output_beside_the_scaled_source_and_draws_the_skeleton():
    from solvers.pipeline.overlay import OUTPUT_COLOUR, FrameMarks, overlay_frame

    src = np.full((200, 300, 3), 60, np.uint8)  # 3:2 source, twice the output's height
    out = np.full((100, 133, 3), 200, np.uint8)
    none = np.full((33, 2), np.nan)
    kp = np.full((33, 2), np.nan)
    vis = np.zeros(33)
    kp[[11, 13]] = [[20.0, 40.0], [100.0, 40.0]]  # the left upper arm, horizontal at y = 40
    vis[[11, 13]] = 1.0
    img = overlay_frame(src, out, none, np.zeros(33), kp, vis, FrameMarks(), 7)
    assert img.shape[0] == 100 and img.shape[1] % 2 == 0
    w_src = img.shape[1] - 133
    assert w_src in (150, 151)
    assert np.all(img[60:, : w_src - 1] == 60) and np.all(img[60:, w_src:] == 200)  # below the words
    assert tuple(int(v) for v in img[40, w_src + 60]) == OUTPUT_COLOUR  # on the drawn segment
    marked = overlay_frame(src, out, none, np.zeros(33), none, np.zeros(33), FrameMarks(source_lost=True), 7)
    assert marked[98, 70, 2] > 150 and marked[98, 70, 0] < 80  # the red band at the bottom


def test_pick_thumbnails_worst_then_best():
    from solvers.pipeline.overlay import pick_thumbnails

    worst = np.array([np.nan, 30.0, 5.0, 80.0, 12.0, 50.0])
    picks = pick_thumbnails(worst, count=2)
    assert [f for f, _ in picks] == [4, 6, 3, 5]  # scene frames: 80°, 50° worst; 5°, 12° best
    assert picks[0][1] == "worst: a limb 80° off" and picks[2][1] == "best: every limb within 5°"
    assert [f for f, _ in pick_thumbnails(np.full(5, np.nan))] == [1, 3, 5]
    assert [f for f, _ in pick_thumbnails(np.array([3.0, 4.0]), count=3)] == [2, 1]  # no frame twice


def test_write_overlay_frames_one_png_per_frame(tmp_path):
    from solvers.pipeline.overlay import FrameMarks, write_overlay_frames

    outs = []
    for i in range(3):
        p = tmp_path / f"out_{i}.png"
        cv2.imwrite(str(p), np.full((48, 64, 3), 40 * i, np.uint8))
        outs.append(p)
    sources = (np.full((96, 128, 3), 10 * i, np.uint8) for i in range(3))
    kp, vis = np.full((3, 33, 2), np.nan), np.zeros((3, 33))
    marks = [FrameMarks(), FrameMarks(source_lost=True), FrameMarks()]
    folder = tmp_path / "overlay"
    folder.mkdir()
    res = write_overlay_frames(
        folder, sources, outs, kp, vis, kp, vis, marks, thumbnail_frames=[2], thumbnail_height=24
    )
    assert [p.name for p in res.pngs] == ["overlay_00001.png", "overlay_00002.png", "overlay_00003.png"]
    assert res.size == (128, 48) and res.marked == (2,)
    assert set(res.thumbnails) == {2} and res.thumbnails[2].shape == (24, 64, 3)
    third = cv2.imread(str(res.pngs[2]))
    assert np.all(third[30:40, 70:120] == 80)  # the output frame's own pixels on the right


# --------------------------------------------------------------------------------------------- page
def _images(text):
    return dict(
        re.findall(
            r'<img class="figure" id="([^"]+)" alt="[^"]*" src="data:image/[a-z]+;base64,([^"]+)"', text
        )
    )


def test_report_page_has_every_figure_once_as_a_decodable_png(tmp_path):
    from solvers.pipeline.overlay import side_by_side
    from solvers.pipeline.report_page import DPI, FIG_SIZE, FIGURES, Thumbnail, write_report_page

    report = synthetic_report()
    thumb = side_by_side([np.full((50, 50, 3), 90, np.uint8), np.full((50, 80, 3), 170, np.uint8)], 40)
    thumbs = [Thumbnail(21, "worst: a limb 70° off", thumb)]
    page = write_report_page(
        report, tmp_path / "r.html", thumbnails=thumbs, overlay=tmp_path / "r_overlay.mp4"
    )
    text = (tmp_path / "r.html").read_text(encoding="utf-8")
    assert page.figures == tuple(f[0] for f in FIGURES) and page.thumbnails == (21,)
    assert page.size_bytes == len(text.encode("utf-8"))
    images = _images(text)
    assert set(images) == {*page.figures, "thumb-21"}
    for fig_id in page.figures:
        png = cv2.imdecode(np.frombuffer(base64.b64decode(images[fig_id]), np.uint8), cv2.IMREAD_COLOR)
        assert png.shape[1] == int(FIG_SIZE[0] * DPI) and png.std() > 5  # drawn, not blank
    jpg = cv2.imdecode(np.frombuffer(base64.b64decode(images["thumb-21"]), np.uint8), cv2.IMREAD_COLOR)
    assert jpg.shape == thumb.shape
    assert "a warning with &lt;b&gt;markup&lt;/b&gt; &amp; an ampersand" in text and "<b>markup" not in text
    assert 'src="r_overlay.mp4"' in text and "frame 21: worst: a limb 70° off" in text


def test_the_same_report_draws_the_same_figures(tmp_path):
    from solvers.pipeline.report_page import fig_limbs, figure_png

    report = synthetic_report()
    assert figure_png(fig_limbs(report)) == figure_png(fig_limbs(report))


def test_a_report_without_quality_numbers_still_draws_every_figure(tmp_path):
    from solvers.pipeline.report_page import FIGURES, write_report_page

    page = write_report_page({"frames": 5, "warnings": []}, tmp_path / "bare.html")
    assert page.figures == tuple(f[0] for f in FIGURES)
    assert set(_images((tmp_path / "bare.html").read_text(encoding="utf-8"))) == set(page.figures)


def test_a_bad_page_name_or_thumbnail_writes_nothing(tmp_path):
    from solvers.errors import SolverInputError
    from solvers.pipeline.report_page import Thumbnail, write_report_page

    with pytest.raises(SolverInputError, match=r"not an \.html"):
        write_report_page(synthetic_report(), tmp_path / "r.json")
    with pytest.raises(SolverInputError, match="thumbnail of frame 3"):
        write_report_page(
            synthetic_report(),
            tmp_path / "r.html",
            thumbnails=[Thumbnail(3, "x", np.zeros((0, 4, 3), np.uint8))],
        )
    assert list(tmp_path.iterdir()) == []


def test_a_wide_pair_is_scaled_to_fit_1920_and_a_lost_source_is_grey():
    from solvers.pipeline.overlay import LOST_COLOUR, SOURCE_COLOUR, FrameMarks, overlay_frame

    src = np.zeros((1080, 1920, 3), np.uint8)
    out = np.zeros((720, 1280, 3), np.uint8)
    kp = np.full((33, 2), np.nan)
    vis = np.zeros(33)
    kp[[23, 24]] = [[400.0, 900.0], [1400.0, 900.0]]  # the hips' line, source pixels
    vis[[23, 24]] = 1.0
    none = np.full((33, 2), np.nan)
    img = overlay_frame(src, out, kp, vis, none, np.zeros(33), FrameMarks(), 1)
    assert img.shape == (540, 1920, 3)  # 960 + 960 at 540: half the source, 3/4 of the output
    assert tuple(int(v) for v in img[450, 450]) == SOURCE_COLOUR  # (900, 900) scaled by 1/2
    lost = overlay_frame(src, out, kp, vis, none, np.zeros(33), FrameMarks(source_lost=True), 1)
    assert tuple(int(v) for v in lost[450, 450]) == LOST_COLOUR
