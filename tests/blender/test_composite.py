"""Render + composite over a plate (issue #6 §2): lighting, shadow catcher, compositor, MP4/PNG.

The bpy-free parts (the lighting estimate, the Poisson post-pass) are tested in tests/unit/test_plate_*.py.
"""

import dataclasses
import importlib
import math
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.clips import read_frames

bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")

W, H = 96, 72
GREY = 128
#: Plate frame f (1-based) has a top strip coding f in its blue channel (BGR order below).
STRIP_ROWS = 10
#: Towards the test's sun, world frame: behind the body (+Y), a little left, 30° high.
SUN_TO_LIGHT_WORLD = (-0.2, 0.85, 0.5)
#: Floor points (z = 0) in the body's shadow (the torso's) and in full light, for that sun.
IN_SHADOW = ((0.4, -1.6, 0.0), (0.4, -1.8, 0.0), (0.4, -2.0, 0.0))
IN_LIGHT = ((-1.2, -1.7, 0.0), (-1.2, -1.0, 0.0))


def _strip_blue(f):
    return 40 + 50 * f


def _addon_module_fixture(name, module_path):
    """A fixture ``name`` that gives ``doasido.doasido_addon.<module_path>`` (the add-on registered first)."""

    @pytest.fixture(name=name)
    def module(doasido):
        return importlib.import_module(f"doasido.doasido_addon.{module_path}")

    return module


composite = _addon_module_fixture("composite", "render.composite")
composite_lighting = _addon_module_fixture("composite_lighting", "render.lighting")
composite_nodes = _addon_module_fixture("composite_nodes", "render.nodes")
composite_border = _addon_module_fixture("composite_border", "render.border")


# ------------------------------------------------------------------ the Blender pipeline


def _write_plate(folder, n=3):
    frames = []
    for f in range(1, n + 1):
        img = np.full((H, W, 3), GREY, np.uint8)  # BGR
        img[:STRIP_ROWS, :, 0] = _strip_blue(f)
        cv2.imwrite(str(folder / f"plate_{f:04d}.png"), img)
        frames.append(img)
    return folder / "plate_0001.png", frames


def _pixel(scene, cam, xyz):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    p = world_to_camera_view(scene, cam, Vector(xyz))
    col, row = int(p.x * W), int((1.0 - p.y) * H)
    assert 0 <= col < W and 0 <= row < H and p.z > 0, (xyz, p)
    return row, col


def _scene_with_body(doasido, tmp_path):
    from doasido.doasido_addon.render import composite
    from doasido.doasido_addon.render import lighting as composite_lighting
    from doasido.doasido_addon.render import nodes as composite_nodes
    from doasido.doasido_addon.scene import body
    from doasido.solvers.plate.lighting import estimate_lighting

    first, plates = _write_plate(tmp_path)
    body.add_body(bpy.context)  # T-pose, soles at z = 0, facing −Y
    sc = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    sc.collection.objects.link(cam)
    cam.location = (0.0, -7.0, 2.0)
    cam.rotation_euler = (math.radians(77.0), 0.0, 0.0)
    sc.camera = cam
    sc.frame_start, sc.frame_end = 1, 3
    composite.setup_render(sc, resolution=(W, H), samples=2, denoise=False)
    bpy.context.view_layer.update()
    est = estimate_lighting(plates[0][STRIP_ROWS:, :, ::-1])
    # A sun 30° high behind the body: its shadow falls towards the camera, onto open floor.
    to_light_world = np.array(SUN_TO_LIGHT_WORLD) / np.linalg.norm(SUN_TO_LIGHT_WORLD)
    rot_world_from_cam = np.array(cam.matrix_world.to_3x3())
    est = dataclasses.replace(
        est, sun_strength=6.0, sun_direction_cam=rot_world_from_cam.T @ to_light_world, ambient=0.3
    )
    floor = composite_lighting.add_shadow_catcher(sc)
    lights = composite_lighting.apply_lighting(sc, est)
    tree = composite_nodes.build_compositor(sc, first, 3, lighting=est)
    return sc, cam, plates, floor, lights, tree


def test_render_composite_over_plate_to_mp4_and_pngs(doasido, composite, composite_lighting, tmp_path):
    from doasido.solvers.errors import OutputError

    sc, cam, plates, floor, lights, _tree = _scene_with_body(doasido, tmp_path)
    assert floor.is_shadow_catcher and abs(floor.matrix_world.translation.z) < 1e-9
    lo, hi = composite_lighting.camera_floor_rect(sc)
    assert lo[0] < -2.0 and hi[0] > 2.0 and lo[1] < -6.5 and hi[1] > 10.0
    assert 29.0 < lights.sun_elevation_deg < 31.0
    mp4, pngs = tmp_path / "out.mp4", tmp_path / "png"
    res = composite.render_video(sc, mp4, png_dir=pngs)
    assert res.n_frames == 3 and [p.name for p in res.png_paths] == [f"frame_000{f}.png" for f in (1, 2, 3)]
    assert not list(tmp_path.glob(".*part*"))  # the temporary folder is gone

    frames = [cv2.imread(str(p)) for p in res.png_paths]
    for f, (img, plate) in enumerate(zip(frames, plates, strict=True), start=1):
        assert img.shape == (H, W, 3)
        # Above the horizon, away from the body: the plate, bit-exact, and the right frame of the sequence.
        np.testing.assert_array_equal(img[:STRIP_ROWS, :20], plate[:STRIP_ROWS, :20])
        assert int(img[2, 5, 0]) == _strip_blue(f)
    img = frames[0].astype(int)
    # The body where it is: skin (R > B) instead of the grey plate.
    for z in (0.95, 1.3):
        r, c = _pixel(sc, cam, (0.0, 0.0, z))
        assert img[r, c, 2] > img[r, c, 0] + 15, img[r, c]  # the plate is neutral grey: R == B
    # The shadow catcher darkens the floor where the torso's shadow falls...
    shadow = [img[_pixel(sc, cam, p)].mean() for p in IN_SHADOW]
    assert max(shadow) < GREY - 25, shadow
    # ...and leaves the lit floor beside it as it was.
    lit = [img[_pixel(sc, cam, p)].mean() for p in IN_LIGHT]
    assert min(lit) > GREY - 4, lit

    decoded = read_frames(mp4)
    first = decoded[0]
    assert len(decoded) == 3 and first.shape == (H, W, 3)
    assert abs(int(first[2, 5, 0]) - _strip_blue(1)) < 10  # lossy H.264, but the same picture

    # Never overwrite without overwrite=True; nothing is touched.
    before = (mp4.read_bytes(), res.png_paths[0].read_bytes())
    with pytest.raises(OutputError, match="exists"):
        composite.render_video(sc, mp4)
    with pytest.raises(OutputError, match="exists"):
        composite.render_video(sc, tmp_path / "other.mp4", png_dir=pngs)
    assert not (tmp_path / "other.mp4").exists()
    assert (mp4.read_bytes(), res.png_paths[0].read_bytes()) == before
    sc.frame_end = 1
    again = composite.render_video(sc, mp4, overwrite=True)
    assert again.n_frames == 1 and mp4.read_bytes() != before[0]


def test_build_compositor_is_idempotent_and_leaves_other_trees(doasido, composite, composite_nodes, tmp_path):
    from doasido.solvers.errors import FootageError, SolverInputError

    first, plates = _write_plate(tmp_path, n=2)
    sc = bpy.context.scene
    composite.setup_render(sc, resolution=(W, H), samples=1, denoise=False)
    mine = bpy.data.node_groups.new("user comp", "CompositorNodeTree")
    mine.nodes.new("CompositorNodeRLayers")
    t1 = composite_nodes.build_compositor(sc, first, 2)
    n_nodes = len(t1.nodes)
    t2 = composite_nodes.build_compositor(sc, first, 2, shadow="alpha")
    assert t1 == t2 and sc.compositing_node_group == t2
    assert sorted(g.name for g in bpy.data.node_groups) == sorted([composite_nodes.TREE_NAME, "user comp"])
    assert len(mine.nodes) == 1 and len(t2.nodes) == n_nodes - 3  # no shadow clamp, multiply, region mask
    assert not sc.view_layers[0].cycles.use_pass_shadow_catcher
    assert len([i for i in bpy.data.images if i.filepath.endswith("plate_0001.png")]) == 1
    plate = t2.nodes["Plate"]
    assert (plate.frame_start, plate.frame_duration, plate.frame_offset) == (1, 2, 0)
    assert plate.image.source == "SEQUENCE"
    later = tmp_path / "plate_000005.jpg"  # a sequence numbered from 5, as JPEG with 6 digits
    cv2.imwrite(str(later), plates[0])
    t3 = composite_nodes.build_compositor(sc, later, 2)
    assert t3 == t1 and (t3.nodes["Plate"].frame_start, t3.nodes["Plate"].frame_offset) == (1, 4)
    with pytest.raises(FootageError, match="not found"):
        composite_nodes.build_compositor(sc, tmp_path / "nope_0001.png", 2)
    with pytest.raises(SolverInputError, match="shadow"):
        composite_nodes.build_compositor(sc, first, 2, shadow="soft")


def test_alpha_shadow_mode_renders_the_shadow_from_the_combined_alpha(doasido, composite_nodes, tmp_path):
    from doasido.doasido_addon.render import still as render

    sc, cam, plates, *_ = _scene_with_body(doasido, tmp_path)
    composite_nodes.build_compositor(sc, tmp_path / "plate_0001.png", 3, shadow="alpha")
    sc.frame_set(1)
    out = render.render_still(sc, tmp_path / "still.png")
    img = cv2.imread(str(out)).astype(int)
    np.testing.assert_array_equal(img[:STRIP_ROWS, :20], plates[0][:STRIP_ROWS, :20])
    shadow = [img[_pixel(sc, cam, p)].mean() for p in IN_SHADOW]
    assert max(shadow) < GREY - 25, shadow


def _failed_render_leaves_nothing(composite, monkeypatch, sc, folder, ops, error, match):
    """A render into ``folder/out`` through ``ops`` (for ``bpy.ops.render``) fails and leaves nothing.

    ``render_video`` raises ``error`` (its message matching ``match``); no new file is left in ``folder``
    and ``folder/out`` is empty.
    """
    before = sorted(folder.rglob("*"))
    monkeypatch.setattr(composite.bpy.ops, "render", ops)
    with pytest.raises(error, match=match):
        composite.render_video(sc, folder / "out" / "v.mp4", png_dir=folder / "out" / "png")
    monkeypatch.undo()
    assert sorted(p for p in folder.rglob("*") if p.name != "out") == before
    assert not list((folder / "out").iterdir())


def test_failed_render_leaves_nothing(doasido, composite, composite_nodes, tmp_path, monkeypatch):
    first, _plates = _write_plate(tmp_path, n=1)
    sc = bpy.context.scene
    sc.camera = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    sc.collection.objects.link(sc.camera)
    composite.setup_render(sc, resolution=(W, H), samples=1, denoise=False)
    composite_nodes.build_compositor(sc, first, 1)

    class _Ops:  # a render that writes part of its output, then fails
        def render(self, **_kw):
            Path(bpy.context.scene.render.filepath + "0001-0001.mp4").write_bytes(b"partial")
            raise RuntimeError("Error: simulated render failure")

    _failed_render_leaves_nothing(composite, monkeypatch, sc, tmp_path, _Ops(), RuntimeError, "simulated")
    assert sc.render.image_settings.media_type == "IMAGE"
    assert len(sc.compositing_node_group.nodes) == 12  # the tree as built (the highlight roll-off included)


def test_render_border_traces_only_around_body_and_shadow(doasido, composite, composite_border, tmp_path):
    from doasido.doasido_addon.scene import body

    sc, cam, plates, *_ = _scene_with_body(doasido, tmp_path)
    mesh = next(o for o in sc.objects if o.type == "MESH" and o.doasido.role == "BODY_MESH")
    border = composite_border.fit_render_border(sc, [mesh], margin_px=2)
    assert border is not None and 0.1 < border.fraction < 0.8
    assert sc.render.use_border and not sc.render.use_crop_to_border
    for p in (*IN_SHADOW, (0.0, 0.0, 1.3)):  # the shadow and the body are inside the region
        r, c = _pixel(sc, cam, p)
        assert border.min_x * W <= c <= border.max_x * W and border.min_y * H <= H - r <= border.max_y * H
    sc.frame_end = 1
    res = composite.render_video(sc, tmp_path / "b.mp4", png_dir=tmp_path / "png")
    img = cv2.imread(str(res.png_paths[0])).astype(int)
    x0, x1 = int(border.min_x * W), int(np.ceil(border.max_x * W))
    y0, y1 = H - int(np.ceil(border.max_y * H)), H - int(border.min_y * H)  # rows, top down
    outside = np.ones((H, W), bool)
    outside[y0:y1, x0:x1] = False
    assert outside.any()
    # Outside the border: the plate exactly (the Shadow Catcher pass is 0 there and must not blacken it).
    np.testing.assert_array_equal(img[outside], plates[0].astype(int)[outside])
    assert max(img[_pixel(sc, cam, p)].mean() for p in IN_SHADOW) < GREY - 25
    r, c = _pixel(sc, cam, (0.0, 0.0, 1.3))
    assert img[r, c, 2] > img[r, c, 0] + 15
    # Bodies filling the frame: no border.
    body.add_body(bpy.context, location=(0.0, -6.0, 0.0), name="Near")
    near = next(o for o in sc.objects if o.type == "MESH" and o.name.startswith("Near"))
    assert composite_border.fit_render_border(sc, [mesh, near]) is None and not sc.render.use_border


def test_render_settings_and_checks_before_rendering(doasido, composite, tmp_path):
    from doasido.solvers.errors import OutputError, SceneError, SolverInputError

    sc = bpy.context.scene
    assert composite.setup_render(sc)  # the defaults: 720p, 8 samples, OIDN FAST on the CPU
    c = sc.cycles
    assert (sc.render.resolution_x, sc.render.resolution_y, c.samples, c.device) == (1280, 720, 8, "CPU")
    assert c.use_denoising and (c.denoiser, c.denoising_quality) == ("OPENIMAGEDENOISE", "FAST")
    assert sc.render.film_transparent and sc.view_settings.view_transform == "Standard"
    with pytest.raises(SolverInputError, match="AgX"):
        composite.setup_render(sc, view_transform="Filmic")
    composite.setup_render(sc, resolution=(W, H), samples=1, denoise=False)
    assert not c.use_denoising
    with pytest.raises(OutputError, match=r"\.mp4"):
        composite.render_video(sc, tmp_path / "x.avi")
    with pytest.raises(SceneError, match="camera"):
        composite.render_video(sc, tmp_path / "x.mp4")
    sc.camera = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    sc.collection.objects.link(sc.camera)
    with pytest.raises(SceneError, match="build_compositor"):
        composite.render_video(sc, tmp_path / "x.mp4")
    assert not list(tmp_path.iterdir())


def test_per_frame_borders_follow_a_moving_body(doasido, composite, composite_border, tmp_path):
    """Frame by frame: each frame renders inside its own border; the plate is exact outside it."""
    sc, cam, plates, *_ = _scene_with_body(doasido, tmp_path)
    mesh = next(o for o in sc.objects if o.type == "MESH" and o.doasido.role == "BODY_MESH")
    arm = mesh.parent
    for f, x in ((1, -0.8), (2, 0.0), (3, 0.8)):  # the body walks sideways, keyed on its armature
        arm.location.x = x
        arm.keyframe_insert("location", index=0, frame=f)
    border = composite_border.fit_render_border(sc, [mesh], margin_px=2)
    assert border is not None and [f for f, _b in border.per_frame] == [1, 2, 3]
    boxes = dict(border.per_frame)
    assert all(b is not None and b.fraction < border.fraction for b in boxes.values())
    assert boxes[1].max_x < boxes[3].max_x and boxes[1].min_x < boxes[3].min_x  # it moves right
    assert border.mean_fraction < border.fraction
    assert composite_border.stored_frame_borders(sc) == boxes
    res = composite.render_video(sc, tmp_path / "m.mp4", png_dir=tmp_path / "png")
    assert sc.render.image_settings.media_type == "IMAGE" and "doasido encode" not in bpy.data.scenes
    assert not list(tmp_path.glob(".*part*"))
    for f, (path, plate) in enumerate(zip(res.png_paths, plates, strict=True), start=1):
        img = cv2.imread(str(path)).astype(int)
        b = boxes[f]
        x0, x1 = int(b.min_x * W), int(np.ceil(b.max_x * W))
        y0, y1 = H - int(np.ceil(b.max_y * H)), H - int(b.min_y * H)
        outside = np.ones((H, W), bool)
        outside[y0:y1, x0:x1] = False
        np.testing.assert_array_equal(img[outside], plate.astype(int)[outside])
        assert int(img[2, 5, 0]) == _strip_blue(f)  # the plate sequence still steps with the frames
        sc.frame_set(f)
        r, c = _pixel(sc, cam, (arm.location.x, 0.0, 1.3))
        assert img[r, c, 2] > img[r, c, 0] + 15, (f, img[r, c])  # the body where it is in this frame
    sc.frame_set(1)
    decoded = read_frames(res.mp4)
    assert len(decoded) == 3 and decoded[0].shape == (H, W, 3)
    for fr, path in zip(decoded, res.png_paths, strict=True):  # the MP4 shows the PNGs (lossy)
        assert np.abs(fr.astype(int) - cv2.imread(str(path)).astype(int)).mean() < 6
    # The static border is the union; clearing forgets the per-frame ones; {} forces one animation render.
    assert border.fraction < 0.8, border
    assert sc.render.use_border and sc.render.border_min_x == pytest.approx(border.min_x)
    once = composite.render_video(sc, tmp_path / "u.mp4", png_dir=tmp_path / "u", frame_borders={})
    assert once.n_frames == 3
    composite_border.clear_render_border(sc)
    assert not sc.render.use_border and composite_border.stored_frame_borders(sc) == {}
    static = composite_border.fit_render_border(sc, [mesh], margin_px=2, per_frame=False)
    assert static is not None and static.per_frame == () and composite_border.stored_frame_borders(sc) == {}
    assert static.fraction == pytest.approx(border.fraction)


def test_failed_frame_by_frame_render_leaves_nothing(
    doasido, composite, composite_border, tmp_path, monkeypatch
):
    from doasido.solvers.errors import OutputError

    sc, _cam, _plates, *_ = _scene_with_body(doasido, tmp_path)
    mesh = next(o for o in sc.objects if o.type == "MESH" and o.doasido.role == "BODY_MESH")
    assert composite_border.fit_render_border(sc, [mesh], margin_px=2) is not None
    keep = (sc.render.use_border, sc.render.border_min_x, sc.frame_current)
    real = composite.bpy.ops.render

    class _Ops:  # frame 1 renders, frame 2 is cancelled
        def render(self, **kw):
            if bpy.context.scene.frame_current == 2:
                return {"CANCELLED"}
            return real.render(**kw)

    _failed_render_leaves_nothing(composite, monkeypatch, sc, tmp_path, _Ops(), OutputError, "frame 2")
    assert (sc.render.use_border, sc.render.border_min_x, sc.frame_current) == keep
    assert sc.render.image_settings.media_type == "IMAGE" and "doasido encode" not in bpy.data.scenes
