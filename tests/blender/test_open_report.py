"""Open Report and Load Overlay (issue #16): greyed out until a report exists, the page's URI, the clip.

No transfer runs here: a fake report (``X.json`` and ``X.html``, and a small mp4v ``X_overlay.mp4``) is
written into tmp_path and set as the scene's last report. The browser is never opened (``open_url`` is
replaced).
"""

import os
import re
from types import SimpleNamespace

import pytest

from tests.helpers.clips import write_clip
from tests.helpers.ui import FakeLayout

bpy = pytest.importorskip("bpy")


def _fake_report(tmp_path, stem="shot 1_report"):
    """``stem.json`` and ``stem.html`` in tmp_path, set as the scene's last Run All report; the json path."""
    report = tmp_path / f"{stem}.json"
    report.write_text('{"command": "transfer"}')
    (tmp_path / f"{stem}.html").write_bytes(b"<html>" + b"x" * 3059 + b"</html>")  # 3072 bytes
    bpy.context.scene.doasido.transfer_report = str(report)
    return report


def test_both_buttons_are_greyed_out_with_a_reason_before_any_report(doasido):
    from doasido.operators import load_overlay, open_report
    from doasido.solvers.errors import SceneError

    assert bpy.ops.doasido.open_report.poll() is False
    assert bpy.ops.doasido.load_overlay.poll() is False
    for find in (open_report.report_page_url, load_overlay.overlay_path):
        with pytest.raises(SceneError) as err:
            find(bpy.context.scene)
        assert str(err.value) == "Run All first: no report yet"
    with pytest.raises(RuntimeError, match="Run All first: no report yet"):
        bpy.ops.doasido.open_report()
    with pytest.raises(RuntimeError, match="Run All first: no report yet"):
        bpy.ops.doasido.load_overlay()


def test_a_report_whose_page_is_gone_says_to_run_again(doasido, tmp_path):
    from doasido.operators import open_report
    from doasido.solvers.errors import OutputError

    report = _fake_report(tmp_path)
    (tmp_path / "shot 1_report.html").unlink()
    assert bpy.ops.doasido.open_report.poll() is False
    with pytest.raises(OutputError) as err:
        open_report.report_page_url(bpy.context.scene)
    assert str(err.value) == "shot 1_report.html is not there: run Run All with Quality Report on"
    assert report.exists()  # only the page is missing


def test_open_report_opens_the_page_uri(doasido, tmp_path, monkeypatch, capfd):
    from doasido.operators import open_report

    _fake_report(tmp_path)
    page = tmp_path / "shot 1_report.html"
    url = open_report.report_page_url(bpy.context.scene)
    assert url == page.resolve().as_uri()
    assert url.startswith("file:///") and url.endswith("/shot%201_report.html")
    opened = []
    monkeypatch.setattr(open_report, "open_url", opened.append)
    assert bpy.ops.doasido.open_report.poll() is True
    assert bpy.ops.doasido.open_report() == {"FINISHED"}
    assert opened == [url]
    assert f"Opened {page.resolve()} (3 KiB)" in capfd.readouterr().out
    # The overlay is still missing: its button stays greyed out, with the file's name.
    assert bpy.ops.doasido.load_overlay.poll() is False
    with pytest.raises(
        RuntimeError,
        match=re.escape("shot 1_report_overlay.mp4 is not there: run Run All with Quality Report on"),
    ):
        bpy.ops.doasido.load_overlay()


def test_load_overlay_loads_then_reuses_then_reloads_the_clip(doasido, tmp_path, capfd):
    from doasido.operators import load_overlay

    _fake_report(tmp_path)
    overlay = write_clip(tmp_path / "shot 1_report_overlay.mp4", n=9, size=(128, 48), fps=30.0)
    assert load_overlay.overlay_path(bpy.context.scene) == overlay.resolve()
    assert bpy.ops.doasido.load_overlay.poll() is True
    assert bpy.ops.doasido.load_overlay() == {"FINISHED"}
    out = capfd.readouterr().out
    assert "Loaded 'Report overlay' (shot 1_report_overlay.mp4): 9 frames, 128×48 px, 30 fps" in out
    assert "open a Movie Clip editor to see it" in out  # the factory screen has no Movie Clip editor
    assert len(bpy.data.movieclips) == 1
    clip = bpy.data.movieclips["Report overlay"]
    assert bpy.path.abspath(clip.filepath) == str(overlay.resolve())
    assert (clip.frame_duration, tuple(clip.size), clip.source) == (9, (128, 48), "MOVIE")

    # Again, the file unchanged: the same clip.
    assert bpy.ops.doasido.load_overlay() == {"FINISHED"}
    assert "Reused 'Report overlay'" in capfd.readouterr().out
    assert len(bpy.data.movieclips) == 1 and bpy.data.movieclips[0] == clip

    # A newer Run All rewrote the overlay: the same clip, reloaded from the new file.
    st = overlay.stat()
    write_clip(overlay, n=5, size=(96, 32), fps=30.0)
    os.utime(overlay, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert bpy.ops.doasido.load_overlay() == {"FINISHED"}
    out = capfd.readouterr().out
    assert "Reloaded 'Report overlay' (shot 1_report_overlay.mp4): 5 frames, 96×32 px" in out
    assert len(bpy.data.movieclips) == 1 and bpy.data.movieclips[0] == clip
    assert (clip.frame_duration, tuple(clip.size)) == (5, (96, 32))


def test_load_overlay_shows_the_clip_in_every_movie_clip_editor(doasido, tmp_path, capfd):
    _fake_report(tmp_path)
    write_clip(tmp_path / "shot 1_report_overlay.mp4", n=4, size=(64, 32))
    areas = bpy.context.window.screen.areas
    editors = [a for a in areas if a.type in ("OUTLINER", "PROPERTIES")][:2]
    assert len(editors) == 2
    for area in editors:
        area.type = "CLIP_EDITOR"
    assert bpy.ops.doasido.load_overlay() == {"FINISHED"}
    assert "4 frames, 64×32 px, 30 fps; shown in 2 Movie Clip editors" in capfd.readouterr().out
    clip = bpy.data.movieclips["Report overlay"]
    assert [a.spaces.active.clip for a in editors] == [clip, clip]


class _IconLayout(FakeLayout):
    """A FakeLayout that also records each operator button's icon: ``("icon", idname, icon)``."""

    def column(self, *_args, **_kw):
        return _IconLayout(self.log, self.props)

    row = box = split = column

    def operator(self, idname, **kw):
        self.log.append(("icon", idname, kw.get("icon", "NONE")))
        return super().operator(idname, **kw)


def test_the_transfer_panel_draws_both_buttons_before_any_run(doasido):
    from doasido.doasido_addon import panels

    log: list = []
    panels.DOASIDO_PT_transfer.draw(SimpleNamespace(layout=_IconLayout(log)), bpy.context)
    buttons = {e[1]: e[2] for e in log if e[0] == "icon"}
    assert buttons["doasido.open_report"] == "URL" and buttons["doasido.load_overlay"] == "FILE_MOVIE"
    icons = bpy.types.UILayout.bl_rna.functions["operator"].parameters["icon"].enum_items
    assert all(icon in icons for icon in buttons.values())
