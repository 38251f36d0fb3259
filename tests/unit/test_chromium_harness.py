"""tests.helpers.chromium: the headless-Chromium harness behind the report-page test (#16).

Known answers on tiny pages written here: figures of known pixels, a console error, an uncaught exception, a
missing image and a blank page. Skips with the harness's reason where chromium cannot run.
"""

import base64
import time

import cv2
import numpy as np
import pytest

from tests.helpers.chromium import (
    Box,
    Browser,
    ChromiumError,
    ChromiumTimeoutError,
    chromium_path,
    crop,
    open_page,
    page_is_blank,
    region_is_blank,
    skip_reason,
)


@pytest.fixture(scope="module")
def browser():
    reason = skip_reason()
    if reason:
        pytest.skip(reason)
    with Browser() as b:
        yield b


def _gradient():
    """(40, 120, 3) uint8 BGR: blue rises 0..238 left to right, green falls 240..3 top to bottom, red 77."""
    h, w = 40, 120
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = (np.arange(w) * 2)[None, :]
    img[..., 1] = (240 - np.arange(h) * 6)[:, None]
    img[..., 2] = 77
    return img


def _checkerboard():
    """(48, 64, 3) uint8 BGR: 8-pixel squares, dark red (0, 0, 160) and pale yellow (200, 240, 250)."""
    ij = np.add.outer(np.arange(48) // 8, np.arange(64) // 8) % 2
    return np.where(ij[..., None] == 0, np.uint8([0, 0, 160]), np.uint8([200, 240, 250])).astype(np.uint8)


def _write_page(tmp_path, body, head=""):
    page = tmp_path / "page.html"
    page.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'>{head}</head>"
        f"<body style='margin:0;background:#fff'>{body}</body></html>"
    )
    return page


def test_two_figures_are_found_drawn_and_match_their_pixels(browser, tmp_path):
    grad, check = _gradient(), _checkerboard()
    cv2.imwrite(str(tmp_path / "grad.png"), grad)
    check_uri = "data:image/png;base64," + base64.b64encode(cv2.imencode(".png", check)[1].tobytes()).decode()
    page = _write_page(
        tmp_path,
        "<h1>Report</h1><figure id='f1'><img id='grad' alt='a gradient' src='grad.png'>"
        "<figcaption>gradient</figcaption></figure>"
        "<div style='height:1500px'></div>"  # the second figure: below the 900 px viewport, lazy, embedded
        f"<img class='figure' id='check' alt='a checkerboard' src='{check_uri}' loading='lazy'>"
        "<img id='logo' src='grad.png'>",  # not a figure: matches neither 'figure img' nor 'img.figure'
        head="<title>Two figures</title>",
    )
    res = browser.open_page(page)
    assert res.errors == () and res.warnings == ()
    assert res.title == "Two figures"
    assert res.url == page.resolve().as_uri()
    assert [(f.id, f.alt) for f in res.figures] == [("grad", "a gradient"), ("check", "a checkerboard")]
    assert [(f.natural_width, f.natural_height) for f in res.figures] == [(120, 40), (64, 48)]
    assert all(f.loaded and f.tag == "img" for f in res.figures)
    assert res.figures[0].src.endswith("/grad.png")
    assert res.figures[1].src == f"{check_uri[:40]}...({len(check_uri)} characters)"
    shot = res.screenshot
    assert shot.dtype == np.uint8 and shot.ndim == 3 and shot.shape[1] == 1280
    # The whole page, not the 900 px viewport.
    assert shot.shape[0] == res.content_height > 1500 and not res.truncated
    assert not page_is_blank(shot)
    for fig, img in zip(res.figures, (grad, check), strict=True):
        assert (fig.box.width, fig.box.height) == (img.shape[1], img.shape[0])  # drawn at natural size
        assert not region_is_blank(shot, fig.box)
        drawn = crop(shot, fig.box).astype(np.float64)
        assert drawn.shape == img.shape
        np.testing.assert_allclose(drawn.mean(axis=(0, 1)), img.mean(axis=(0, 1)), atol=2.0)
        assert np.abs(drawn - img).mean() < 2.0  # the same picture, not just the same mean colour
    assert res.figures[1].box.y > 1500  # page coordinates, below the spacer


def test_a_scaled_figure_has_its_drawn_box_and_its_natural_size(browser, tmp_path):
    grad = _gradient()
    cv2.imwrite(str(tmp_path / "grad.png"), grad)
    res = browser.open_page(
        _write_page(tmp_path, "<figure style='margin:10px'><img src='grad.png' style='width:240px'></figure>")
    )
    (fig,) = res.figures
    assert (fig.natural_width, fig.natural_height) == (120, 40)
    assert (fig.box.x, fig.box.width, fig.box.height) == (10.0, 240.0, 80.0)
    drawn = crop(res.screenshot, fig.box, inset=2).astype(np.float64)  # 2x bilinear: edges blend with white
    assert drawn.shape == (76, 236, 3) and not region_is_blank(res.screenshot, fig.box)
    np.testing.assert_allclose(drawn.mean(axis=(0, 1)), grad[1:-1, 1:-1].mean(axis=(0, 1)), atol=1.5)


def test_console_error_is_reported(browser, tmp_path):
    res = browser.open_page(
        _write_page(tmp_path, "<p>x</p><script>console.log('fine'); console.error('boom')</script>")
    )
    assert [(m.source, m.level, m.text) for m in res.messages] == [("console", "error", "boom")]
    assert res.errors == res.messages and res.figures == ()


def test_uncaught_exception_is_reported(browser, tmp_path):
    res = browser.open_page(_write_page(tmp_path, "<p>x</p><script>throw new Error('x')</script>"))
    assert len(res.errors) == 1
    err = res.errors[0]
    assert err.source == "exception" and "Error: x" in err.text and err.url.endswith("page.html")


def test_missing_image_is_a_load_error_and_a_figure_of_zero_size(browser, tmp_path):
    res = browser.open_page(_write_page(tmp_path, "<figure><img id='gone' src='missing.png'></figure>"))
    assert [(m.source, m.level) for m in res.errors] == [("network", "error")]
    assert res.errors[0].url.endswith("/missing.png") and "ERR_FILE_NOT_FOUND" in res.errors[0].text
    (fig,) = res.figures
    assert fig.id == "gone" and fig.complete and fig.natural_width == 0 and not fig.loaded


def test_blank_white_page_is_blank(tmp_path):
    reason = skip_reason()
    if reason:
        pytest.skip(reason)
    res = open_page(_write_page(tmp_path, ""), width=320, height=200)  # its own browser, started and closed
    assert res.messages == () and res.figures == ()
    assert res.screenshot.shape == (200, 320, 3)
    assert page_is_blank(res.screenshot) and int(res.screenshot.min()) == 255


def test_a_page_that_never_loads_times_out_instead_of_hanging(tmp_path):
    reason = skip_reason()
    if reason:
        pytest.skip(reason)
    page = _write_page(tmp_path, "<script>while (true) {}</script>")
    start = time.monotonic()
    with Browser() as b, pytest.raises(ChromiumTimeoutError, match="did not finish loading within 2 s"):
        b.open_page(page, timeout_s=2.0)
    assert time.monotonic() - start < 30.0  # the browser was stopped too


def test_a_missing_file_is_named(browser, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothere\.html"):
        browser.open_page(tmp_path / "nothere.html")


def test_a_browser_that_fails_to_start_says_why(tmp_path, monkeypatch):
    fake = tmp_path / "fake-chromium"
    fake.write_text(
        "#!/bin/sh\necho 'libnss3.so: cannot open shared object file' >&2\n"
        "echo 'ERROR:dbus/bus.cc:405] Failed to connect to the bus' >&2\nexit 127\n"  # noise, left out
    )
    fake.chmod(0o755)
    monkeypatch.setenv("DOASIDO_CHROMIUM", str(fake))
    assert chromium_path() == str(fake)
    with pytest.raises(
        ChromiumError, match=r"\(exit code 127\): libnss3\.so: cannot open shared object file$"
    ):
        Browser(timeout_s=10.0).start()
    monkeypatch.setenv("DOASIDO_CHROMIUM", str(tmp_path / "absent"))
    assert chromium_path() is None


def test_region_is_blank_known_answers():
    img = np.full((20, 30, 3), 200, np.uint8)
    assert page_is_blank(img) and region_is_blank(img, Box(2, 2, 10, 10))
    img[5:15, 10:20] = _checkerboard()[:10, :10]
    assert not page_is_blank(img)
    assert not region_is_blank(img, Box(10, 5, 10, 10))
    assert region_is_blank(img, Box(0, 0, 9, 20), inset=0)  # left of the patch
    assert region_is_blank(img, Box(40, 0, 5, 5))  # outside the image: no pixels
    assert crop(img, Box(10.0, 5.0, 10.0, 10.0)).shape == (10, 10, 3)
    assert crop(img, Box(-5, -5, 10, 10)).shape == (5, 5, 3)  # clipped to the image
    assert crop(img, Box(10.4, 4.6, 10.0, 10.0)).shape == (
        10,
        10,
        3,
    )  # edges rounded: rows 5..14, cols 10..19
    assert np.array_equal(crop(img, Box(10.4, 4.6, 10.0, 10.0)), img[5:15, 10:20])
    assert Box(10, 5, 10, 10).pixel_slices(img.shape, inset=1) == (slice(6, 14), slice(11, 19))
