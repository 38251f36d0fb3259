"""The character's grade in the compositor is the numpy grade the fit predicts with (issue #15)."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


def test_the_compositor_grade_and_roll_off_match_apply_grade(doasido, tmp_path):
    import cv2
    from doasido.doasido_addon.render import nodes
    from doasido.solvers.plate.grade import BLOWN_LINEAR, CharacterGrade, apply_grade

    scene = bpy.context.scene
    w = 64
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = w, 4, 100
    scene.view_settings.view_transform, scene.view_settings.look = "Standard", "None"
    scene.render.dither_intensity = 0.0
    scene.render.engine, scene.cycles.samples = "CYCLES", 1
    # A linear ramp 0..6 (three channels at different levels): a 16-bit non-colour PNG of x / 8, times 8.
    q = np.zeros((4, w, 3), np.uint16)
    ramp = np.linspace(0.0, 6.0, w)
    for k, f in enumerate((1.0, 0.5, 0.25)):
        q[..., k] = np.round(ramp * f / 8 * 65535)
    cv2.imwrite(str(tmp_path / "ramp.png"), q[..., ::-1])
    x = q[0].astype(np.float64) / 65535 * 8  # (w, 3) RGB
    img = bpy.data.images.load(str(tmp_path / "ramp.png"))
    img.colorspace_settings.name = "Non-Color"
    tree = bpy.data.node_groups.new("t", "CompositorNodeTree")
    tree.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    im = tree.nodes.new("CompositorNodeImage")
    im.image = img
    mul = tree.nodes.new("ShaderNodeMix")
    mul.data_type, mul.blend_type = "RGBA", "MULTIPLY"
    nodes._set_input(mul, "Factor_Float", 1.0)
    nodes._set_input(mul, "B_Color", (8.0, 8.0, 8.0, 1.0))
    cdl = tree.nodes.new("CompositorNodeColorBalance")
    cdl.inputs["Type"].default_value = "Offset/Power/Slope (ASC-CDL)"
    grade = CharacterGrade(np.array([0.7, 0.9, 1.2]), np.array([0.01, 0.02, 0.0]), 1.15)
    nodes._set_cdl(cdl, grade)
    roll = tree.nodes.new("CompositorNodeCurveRGB")
    nodes._set_rolloff(roll)
    out = tree.nodes.new("NodeGroupOutput")
    tree.links.new(im.outputs["Image"], nodes._input(mul, "A_Color"))
    tree.links.new(nodes._output(mul, "Result_Color"), cdl.inputs["Image"])
    tree.links.new(cdl.outputs["Image"], roll.inputs["Image"])
    tree.links.new(roll.outputs["Image"], out.inputs["Image"])
    scene.compositing_node_group = tree
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth, settings.color_mode = "PNG", "16", "RGB"
    scene.render.filepath = str(tmp_path / "out.png")
    bpy.ops.render.render(write_still=True)
    got = cv2.imread(str(tmp_path / "out.png"), cv2.IMREAD_UNCHANGED)[1, :, ::-1].astype(np.float64) / 65535
    got = np.where(got <= 0.04045, got / 12.92, ((got + 0.055) / 1.055) ** 2.4)
    want = apply_grade(x, grade, nodes.rolloff_lut())
    np.testing.assert_allclose(got, want, atol=2e-3)
    assert want.max() < BLOWN_LINEAR  # a highlight of 6 stays below sRGB 250: never blown
    assert not any(g.name.startswith("doasido roll-off") for g in bpy.data.node_groups)  # its probe is gone
