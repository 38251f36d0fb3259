"""Nothing lost, nothing stale, the same on every machine (issue #12): keys, inputs, Ctrl-C, limits, pins.

Each test here names the point of issue #12 it is the regression test for. The ones that need rendered
footage share test_transfer.py's session clips (tiny Cycles renders, once per session).
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.batch import BATCH, batch_env, one_error_line, run_batch
from tests.helpers.bvh import write_step_bvh
from tests.helpers.clips import write_grey_clip
from tests.helpers.scenes import source_and_target_bodies

bpy = pytest.importorskip("bpy")


# --------------------------------------------------------------------------- 1. machine-independent keys
def test_render_key_parts_of_a_floor_at_minus_zero_and_zero_are_equal(doasido):
    """Regression for #12.1: the floor at round(-1e-6, 4) = -0.0 re-rendered every frame on a re-run."""
    from types import SimpleNamespace

    from doasido.doasido_addon.transfer import keys as tk

    def level(height):
        return SimpleNamespace(height=height, lo=np.array([-0.0, 0.1]), hi=np.array([0.5, 0.6]),
                               frames=np.ones(8, bool))  # fmt: skip

    keys = [tk.key_digest(tk.levels_key([level(h)])) for h in (0.0, -0.0, -1e-6, 2e-6, round(-1e-6, 4))]
    assert len(set(keys)) == 1
    assert tk.key_digest(tk.levels_key([level(0.01)])) != keys[0]  # a real change still counts


def test_the_grade_and_appearance_key_parts_are_quantised(doasido):
    """Regression for #15: a fitted grade's last bits, or -0.0 against 0.0, do not re-render the frames."""
    from doasido.doasido_addon.transfer import keys as tk

    def grade(power, offset=0.0):
        return {"slope_rgb": [0.8, 1.0, 1.2], "offset_rgb": [offset, 0.01, 0.02], "power": power,
                "sun_scale": 0.45, "ambient_scale": 0.9}  # fmt: skip

    same = {
        tk.key_digest(tk.grade_key(grade(p, o)))
        for p, o in ((1.25, 0.0), (1.25 + 1e-12, -0.0), (1.2500001, 0.0))
    }
    assert len(same) == 1 and tk.key_digest(tk.grade_key(grade(1.26))) not in same

    def look(a_star, share):
        region = {"median_lab": [50.0, a_star, 10.0], "pixel_count": 900, "samples": 900, "frames_used": 7}
        return {"torso": region, "legs": {**region, "median_lab": None}, "blown_share": share,
                "person_pixels": 4000, "blown_pixels": 0, "frames": 7}  # fmt: skip

    keys = {tk.key_digest(tk.appearance_key(look(a, b))) for a, b in ((0.0, 0.0), (-0.0, -0.0), (1e-5, 1e-8))}
    assert len(keys) == 1 and tk.key_digest(tk.appearance_key(look(0.01, 0.0))) not in keys
    assert tk.appearance_key(None) == "none"


def test_every_stage_key_covers_the_code_it_runs(doasido):
    """Regression for #12.2: landmarks, kinematics and camera were missing from the estimate's key."""
    from doasido.doasido_addon.transfer import keys as tk
    from doasido.solvers.io.cache_key import module_closure

    est = set(module_closure(tk.STAGE_CODE["estimate"]))
    assert {"solvers/body/landmarks.py", "solvers/body/kinematics.py", "solvers/body/camera.py"} <= est
    assert {"solvers/pipeline/pose_pass.py", "solvers/source/motion_estimation.py"} <= est  # the moved job's
    assert {"solvers/target/shape.py", "solvers/target/texture.py"} <= set(
        module_closure(tk.STAGE_CODE["target"])
    )
    assert {"doasido_addon/render/composite.py", "solvers/body/makehuman.py"} <= set(
        module_closure(tk.STAGE_CODE["render"])
    )
    assert len({tk.stage_code_digest(s) for s in tk.STAGE_CODE}) == len(tk.STAGE_CODE)


# ----------------------------------------------------------------------- 3. an output is never an input
def test_the_transfer_never_writes_over_its_inputs(doasido, tmp_path):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import OutputError

    source = write_grey_clip(tmp_path / "source.mp4", fourcc="mp4v")
    target = write_grey_clip(tmp_path / "target.avi", n=5)
    contacts = tmp_path / "contacts.json"
    contacts.write_text('{"contacts": []}')
    data = {p: p.read_bytes() for p in (source, target, contacts)}
    link = tmp_path / "same as source.mp4"
    link.symlink_to(source)
    cases = [
        ({"mp4": source}, {}, "--out .* is the --source input"),
        ({"mp4": link}, {}, "--out .* is the --source input"),
        ({"mp4": tmp_path / "x.mp4", "report": contacts}, {"contacts": str(contacts)}, "is the --contacts"),
    ]
    for outs, settings, message in cases:
        with pytest.raises(OutputError, match=message):
            tf.TransferJob(source, [target], tf.TransferSettings(**settings),
                           tf.TransferOutputs(**outs, overwrite=True))  # fmt: skip
    assert {p: p.read_bytes() for p in data} == data
    assert len(bpy.data.objects) == 0


def test_bvh_export_over_its_own_motion_is_refused(doasido, model, tmp_path):
    motion = tmp_path / "walk.bvh"
    write_step_bvh(motion, model.rest(None).joints, n=10)
    before = motion.read_bytes()
    r = run_batch(
        "bvh", "--motion", motion, "--out", tmp_path / "w.blend", "--export-bvh", motion, "--overwrite"
    )
    assert r.returncode == 2
    assert "--export-bvh" in one_error_line(r) and "never an input" in r.stderr
    assert motion.read_bytes() == before and not (tmp_path / "w.blend").exists()


# --------------------------------------------------------------------------------------------- 6. limits
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["bvh", "--motion", "m.bvh", "--fps", "0", "--out", "x.blend"], "--fps 0: use 1-480"),
        (["bvh", "--motion", "m.bvh", "--fps", "100000", "--out", "x.blend"], "--fps 100000: use 1-480"),
        (["bvh", "--motion", "m.bvh", "--fps", "nan", "--out", "x.blend"], "--fps nan: use 1-480"),
        (["bvh", "--motion", "", "--out", "x.blend"], "--motion: no file chosen"),
        (
            ["bench-contacts", "--trc", "b/w.trc", "--grf", "g.mot", "--out", "b"],
            "--out b holds the --trc input",
        ),
        (["body", "--out", "x.blend", "--samples", "0"], "--samples 0: use 1-"),
        (["body", "--out", "x.blend", "--samples", "-5"], "--samples -5: use 1-"),
        (
            [
                "transfer",
                "--source",
                "s.mp4",
                "--target",
                "t.mp4",
                "--person",
                "5",
                "--out",
                "o.mp4",
                "--report",
                "r.json",
            ],
            r"write X,Y[@FRAME]",
        ),
        (
            [
                "transfer",
                "--source",
                "s.mp4",
                "--target",
                "t.mp4",
                "--target-person",
                "1,2",
                "--target-person",
                "3,4",
                "--out",
                "o.mp4",
                "--report",
                "r.json",
            ],
            "2 --target-person pins for 1",
        ),
    ],
)
def test_numbers_out_of_range_are_one_line_errors(doasido, tmp_path, args, message):
    """Regression for #12.6: --fps 0 kept the file's rate, --fps 100000 took 3 GB, --samples 0 rendered."""
    r = run_batch(*args, cwd=tmp_path)
    assert r.returncode == 2
    assert message in one_error_line(r)
    assert list(tmp_path.iterdir()) == []


def test_an_empty_bvh_path_says_no_file_chosen(doasido):
    from doasido.doasido_addon.scene import mocap
    from doasido.solvers.errors import SolverInputError

    for empty in ("", ".", "  "):
        with pytest.raises(SolverInputError, match="no BVH file chosen"):
            mocap.import_bvh(bpy.context, empty)
    assert len(bpy.data.objects) == 0


def test_a_nan_contact_position_says_not_finite(doasido, tmp_path):
    from doasido.doasido_addon.scene import body, retarget
    from doasido.solvers.errors import SolverInputError

    tgt = body.add_body(bpy.context, name="Target").armature
    bad = tmp_path / "c.json"
    bad.write_text('{"contacts": [{"joint": "left_hand", "start": 1, "end": 4, "position": [0, NaN, 1]}]}')
    with pytest.raises(SolverInputError, match=r"contact 0: position is not finite") as err:
        retarget.contacts_from_json(bpy.context.scene, tgt, bad)
    assert "(3,)" not in str(err.value)
    assert retarget.contacts_of(bpy.context.scene, tgt) == []


def test_a_garbage_face_model_fails_before_any_work(doasido, tmp_path, _cache_root):
    from doasido.doasido_addon.scene import target
    from doasido.solvers.errors import ModelFileError

    video = write_grey_clip(tmp_path / "person.avi")
    garbage = tmp_path / "face.onnx"
    garbage.write_bytes(b"\x00 not a model \xff" * 64)
    footage = _cache_root / "doasido" / "footage"
    before = sorted(footage.iterdir()) if footage.is_dir() else []
    t0 = time.perf_counter()
    with pytest.raises(ModelFileError, match="cannot load face restoration model") as err:
        target.build_target_job(bpy.context, [video], face_model=garbage)
    assert time.perf_counter() - t0 < 10.0 and "\n" not in str(err.value)
    assert (sorted(footage.iterdir()) if footage.is_dir() else []) == before  # nothing decoded


# ------------------------------------------------------------ 5. only the Target (and the artist's) render
def test_only_the_target_renders_other_bodies_are_hidden_with_a_warning(doasido):
    from doasido.doasido_addon.scene import body
    from doasido.doasido_addon.transfer import keys as tk
    from doasido.doasido_addon.transfer import render as transfer_render
    from doasido.doasido_addon.transfer.state import TransferState

    ctx = bpy.context
    src = body.add_body(ctx, name="Source").armature
    tgt = body.add_body(ctx, name="Target").armature
    extra = body.add_body(ctx, name="Body").armature
    chair = bpy.data.objects.new("Chair", bpy.data.meshes.new("Chair"))
    ctx.scene.collection.objects.link(chair)
    state = TransferState(Path("/nowhere/s.mp4"), [], settings=None, outputs=None)
    state.source_arm, state.target_arm = src, tgt
    hidden = transfer_render.hide_other_bodies(state, ctx.scene)
    assert {ob.name for ob in hidden} >= {extra.doasido.mesh.name}
    assert extra.doasido.mesh.hide_render and not tgt.doasido.mesh.hide_render and not chair.hide_render
    (warning,) = state.warnings
    assert "'Body' was hidden for the render" in warning
    # The artist's own object is part of the render key; a doasido body is not.
    key = tk.key_digest(tk.scene_objects_key(ctx.scene))
    chair.location.x += 0.5
    ctx.view_layer.update()
    assert tk.key_digest(tk.scene_objects_key(ctx.scene)) != key


# ----------------------------------------------------------------------- 10. an unreachable contact warns
def test_an_unreachable_contact_is_a_warning_naming_it(doasido, capfd):
    from doasido.doasido_addon.scene import retarget

    _src, tgt = source_and_target_bodies()
    scene = bpy.context.scene
    assert bpy.ops.doasido.detect_contacts() == {"FINISHED"}  # the feet stay on the floor
    far = retarget.add_contact(scene, tgt, "left_hand", 10, 14, (0.3, 0.0, 3.0))  # 3 m up
    capfd.readouterr()
    assert bpy.ops.doasido.retarget() == {"FINISHED"}
    assert "contacts NOT MET" in scene.doasido.retarget_status
    out = capfd.readouterr()
    text = out.out + out.err
    assert "Warning" in text and f"contact '{far.name}' (left_hand, frames 10-14) is missed by up to" in text


# ------------------------------------------------------------------------------------------- 4. Ctrl-C
def _start(args, cache):
    """The batch command in a subprocess; its stderr lines collected in a list as they come."""
    import threading

    proc = subprocess.Popen(
        [sys.executable, str(BATCH), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=batch_env(cache),
    )  # fmt: skip
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    return proc, lines


def _wait_for(condition, proc, timeout, what):
    t0 = time.perf_counter()
    while not condition():
        assert proc.poll() is None, f"the command ended before {what}"
        assert time.perf_counter() - t0 < timeout, f"no {what} after {timeout} s"
        time.sleep(0.05)


def _interrupt(args, cache, ready, what, timeout=900):
    """Run a batch command and press Ctrl-C once ``ready()`` is true; no traceback may reach the user.

    Returns:
        (exit status, stderr lines, the value of ``ready()`` at the signal).
    """
    proc, lines = _start(args, cache)
    try:
        _wait_for(ready, proc, timeout, what)
        proc.send_signal(signal.SIGINT)
        at_signal = ready()
        rc = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(0.2)  # the reader thread's last lines
    text = "".join(lines)
    assert rc == 130, text
    assert "Traceback" not in text and "ReferenceError" not in text and "KeyboardInterrupt" not in text
    return rc, lines, at_signal


def _frames(folder):
    return set(folder.rglob("frame_*.png")) if folder.is_dir() else set()


@pytest.mark.slow
def test_ctrl_c_in_the_render_stops_within_a_frame_and_a_rerun_resumes(doasido, clips, tmp_path, _cache_root):
    """Regression for #12.4: Cycles swallowed Ctrl-C and rendered every remaining frame, exiting 0."""
    source, target = clips
    out = tmp_path / "out"
    args = ["transfer", "--source", source, "--target", target, "--height", 240, "--samples", 32,
            "--no-denoise", "--no-quality", "--out", out / "x.mp4", "--report", out / "r.json"]  # fmt: skip
    renders = _cache_root / "doasido" / "transfer" / "render"
    before = _frames(renders)
    _, lines, at_signal = _interrupt(args, _cache_root, lambda: len(_frames(renders) - before), "frame")
    last = lines[-1].strip()
    n = int(last.split("; ")[1].split()[0])
    assert last == f"doasido: interrupted; {n} frames cached, run again to resume", last
    done = len(_frames(renders) - before)
    assert at_signal <= done <= at_signal + 1 and done < 24  # stopped within a frame
    assert not out.exists() or not any(out.iterdir())  # no video, no report
    # Run again: the frames already rendered come from the cache.
    r = run_batch(*args, cache=_cache_root)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout[r.stdout.index("{") :])
    assert report["render"]["frames_from_cache"] >= done and report["frames"] == 24


@pytest.mark.slow
def test_ctrl_c_in_build_target_is_one_line_and_writes_nothing(doasido, clips, tmp_path):
    """Regression for #12.4: Build Target ended in a raw KeyboardInterrupt traceback."""
    _, target = clips
    cache = tmp_path / "fresh cache"  # nothing cached: it decodes and tracks
    out = tmp_path / "out"
    out.mkdir()
    args = ["build-target", "--video", target, "--out", out / "t.blend"]
    _, lines, _ = _interrupt(args, cache, lambda: any((cache / "doasido").rglob("*.jpg")), "decoded frame")
    assert lines[-1].startswith("doasido: interrupted") and "run again to resume" in lines[-1], lines
    assert list(out.iterdir()) == []


# ---------------------------------------------------------------------------------- 9. choose who, headless
@pytest.mark.slow
def test_a_pin_on_nobody_says_so_and_a_pin_outside_the_video_is_refused(
    doasido, clips, tmp_path, _cache_root
):
    from doasido.doasido_addon.scene import target
    from doasido.solvers.errors import SolverInputError, TrackingError
    from doasido.solvers.source.tracking import Pin

    source, clip = clips
    job = target.build_target_job(
        bpy.context, [clip], pins=[Pin(0, point=(3.0, 3.0))]
    )  # the corner: nobody there
    with pytest.raises(TrackingError, match=r"no person found at the pinned point 3,3 in frame 1"):
        for _ in job.steps():
            pass
    with pytest.raises(SolverInputError, match="lies outside the 320x240 video"):
        for _ in target.build_target_job(
            bpy.context, [clip], pins=[Pin(0, box=(400.0, 10.0, 500.0, 200.0))]
        ).steps():
            pass
    with pytest.raises(SolverInputError, match="2 person pins for 1 videos"):
        target.build_target_job(bpy.context, [clip], pins=[None, None])
    r = run_batch("transfer", "--source", source, "--target", clip, "--person", "900,100@2", "--out",
            tmp_path / "o.mp4", "--report", tmp_path / "r.json", cache=_cache_root)  # fmt: skip
    assert r.returncode == 2
    assert "the pinned point 900,100 in frame 2 lies outside the 320x240 video" in one_error_line(r)
    assert list(tmp_path.iterdir()) == []
