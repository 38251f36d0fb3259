"""The batch entry point as pipelines run it: a subprocess, exit codes, one-line errors, no overwrites."""

import json

import pytest

from tests.helpers.batch import one_error_line, run_batch
from tests.helpers.bvh import write_step_bvh

pytest.importorskip("bpy")


@pytest.mark.slow
def test_body_command_saves_renders_and_refuses_to_overwrite(tmp_path, doasido):
    out, png = tmp_path / "dir with space é" / "scene.blend", tmp_path / "dir with space é" / "still.png"
    r = run_batch("body", "--height", "1.80", "--gender", "1.0", "--out", str(out), "--render", str(png),
            "--samples", "2", "--resolution", "96x72")  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout[r.stdout.index("{") :])
    assert abs(report["standing_height_m"] - 1.80) <= 0.005
    assert report["bones"] == 24 and report["vertices"] == 13380
    assert out.stat().st_size > 100_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary files left
    stamp = out.stat().st_mtime_ns
    again = run_batch("body", "--height", "1.70", "--out", str(out))
    assert again.returncode == 2
    assert again.stderr.strip().count("\n") == 0 and "--overwrite" in again.stderr
    assert out.stat().st_mtime_ns == stamp
    # The Blender form `-- <command>` parses the same way.
    r = run_batch("--", "body", "--out", str(out), "--overwrite")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["body", "--out", "x.blend", "--height", "3.5"], "outside the range"),
        (["body", "--out", "x.blend", "--age", "1.5"], r"'age' = 1.5 is outside [0, 1]"),
        (["body", "--out", "x.txt"], "use a .blend file name"),
        (["body", "--out", "x.blend", "--resolution", "big"], "must look like 640x480"),
        (["body"], "required: --out"),
        (["bench-target", "--out", "b", "--size", "big"], "give WIDTHxHEIGHT in pixels"),
        (["bench-target", "--out", "b", "--size", "64x5000"], "must be 128-4096 pixels"),
        (["fly"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, message, doasido):
    r = run_batch(*args, cwd=tmp_path)
    assert r.returncode == 2
    assert message in one_error_line(r)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_retarget_command_holds_a_json_contact_and_refuses_bad_input(tmp_path, doasido, model):
    motion = tmp_path / "step.bvh"
    write_step_bvh(motion, model.rest(None).joints, n=40)
    src = tmp_path / "src.blend"
    r = run_batch("bvh", "--motion", str(motion), "--out", str(src))
    assert r.returncode == 0, r.stderr
    # A hand held still at a spot 4 cm from where the source's is (world space, Z up; scene frames 10-20).
    spot = [0.2, -0.04, 0.9]
    contacts = tmp_path / "hand on box.json"
    contacts.write_text(json.dumps({"contacts": [
        {"joint": "left_hand", "start": 10, "end": 20, "kind": "fixed", "position": spot}]}))  # fmt: skip
    out = tmp_path / "out é.blend"
    r = run_batch("retarget", "--scene", str(src), "--source-body", "Body", "--height", "1.5",
            "--contacts", str(contacts), "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)  # nothing but the JSON on stdout
    assert report["frames"] == 40 and abs(report["target_height_m"] - 1.5) < 0.005
    (hand,) = report["contacts"]
    assert hand["joint"] == "left_hand" and hand["residual_max_mm"] < 10.0
    assert all(w["status"] == "CONVERGED" for w in report["windows"])
    assert out.stat().st_size > 100_000
    # Bad input: one line, exit 2, nothing written or changed.
    stamp = out.stat().st_mtime_ns
    bad = tmp_path / "bad.json"
    bad.write_text('[{"joint": "left_hand", "start": 5, "end": 2, "position": [0, 0, 0]}]')
    unknown = tmp_path / "unknown.json"
    unknown.write_text('[{"joint": "left_paw", "start": 1, "end": 2, "position": [0, 0, 0]}]')
    for args, message in (
        (["--contacts", str(bad), "--out", str(tmp_path / "x.blend")], "start 5 is after end 2"),
        (
            ["--contacts", str(unknown), "--out", str(tmp_path / "x.blend")],
            "contact 0: unknown joint 'left_paw'",
        ),
        (["--contacts", str(contacts), "--out", str(out)], "--overwrite"),
        (["--out", str(tmp_path / "y.blend")], "no doasido body named 'Source'"),
    ):
        named = ["--source-body", "Body"] if "Source" not in message else []
        r = run_batch("retarget", "--scene", str(src), *named, *args)
        lines = [ln for ln in r.stderr.splitlines() if ln.startswith("doasido: error: ")]
        assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr
    assert out.stat().st_mtime_ns == stamp
    assert not (tmp_path / "x.blend").exists() and not (tmp_path / "y.blend").exists()
