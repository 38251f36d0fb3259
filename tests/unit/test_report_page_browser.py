"""The report page in a real browser (issue #16): headless Chromium, no console errors, every figure shown.

Skipped with the reason where Chromium cannot run (the set-up installs Debian's ``chromium`` package when
it runs as root; ``tests/helpers/chromium.py``).
"""

import numpy as np
import pytest

from tests.helpers import chromium
from tests.helpers.reports import synthetic_report

pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def browser():
    reason = chromium.skip_reason()
    if reason:
        pytest.skip(reason)
    with chromium.Browser() as b:
        yield b


def test_the_report_page_opens_clean_and_shows_every_figure(browser, tmp_path):
    from solvers.pipeline.overlay import side_by_side
    from solvers.pipeline.report_page import FIGURES, Thumbnail, write_report_page

    rng = np.random.default_rng(3)
    shots = [rng.integers(0, 255, (60, 80, 3), dtype=np.uint8) for _ in range(4)]
    thumbs = [
        Thumbnail(21, "worst: a limb 70° off", side_by_side(shots[:2], 120)),
        Thumbnail(5, "best: every limb within 6°", side_by_side(shots[2:], 120)),
    ]
    page = write_report_page(synthetic_report(), tmp_path / "report.html", thumbnails=thumbs)
    result = browser.open_page(tmp_path / "report.html", width=1100)
    assert result.errors == (), result.errors
    assert result.title == "doasido report: result.mp4"
    assert not result.truncated and not chromium.page_is_blank(result.screenshot)
    shown = {f.id: f for f in result.figures}
    assert (
        set(shown)
        == {*(fig_id for fig_id, *_ in FIGURES), "thumb-21", "thumb-5"}
        == {
            *page.figures,
            "thumb-21",
            "thumb-5",
        }
    )
    for fig in result.figures:
        assert fig.loaded and fig.natural_width > 0, fig
        assert fig.box.width > 100 and fig.box.height > 50, fig  # laid out, not collapsed
        assert not chromium.region_is_blank(result.screenshot, fig.box), fig.id  # drawn where it is
    # The figures come in the page's order, one under the other, inside the page.
    tops = [shown[fig_id].box.y for fig_id, *_ in FIGURES]
    assert tops == sorted(tops) and tops[-1] + shown[FIGURES[-1][0]].box.height <= result.content_height
    # A thumbnail is drawn at its own size: the screenshot holds its pixels (JPEG-close).
    th = shown["thumb-21"]
    assert (th.natural_width, th.natural_height) == (
        thumbs[0].image_bgr.shape[1],
        thumbs[0].image_bgr.shape[0],
    )
    crop = chromium.crop(result.screenshot, th.box, inset=1).astype(float)
    want = thumbs[0].image_bgr[1:-1, 1:-1].astype(float)
    if crop.shape == want.shape:  # drawn 1:1 (its column is wide enough)
        assert np.mean(np.abs(crop - want)) < 12.0


def test_a_page_without_measurements_opens_clean(browser, tmp_path):
    from solvers.pipeline.report_page import FIGURES, write_report_page

    write_report_page({"frames": 3, "warnings": []}, tmp_path / "bare.html")
    result = browser.open_page(tmp_path / "bare.html")
    assert result.errors == ()
    assert [f.id for f in result.figures] == [fig_id for fig_id, *_ in FIGURES]
    assert all(f.loaded and not chromium.region_is_blank(result.screenshot, f.box) for f in result.figures)
