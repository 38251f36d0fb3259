"""The target body carries its free-form offsets, and the shape sliders keep them (issue #5 §1)."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


def _coordinates(mesh):
    co = np.empty(len(mesh.data.vertices) * 3, dtype=np.float32)
    mesh.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def test_target_body_keeps_its_offsets_through_slider_changes(doasido, model):
    from doasido.doasido_addon.scene import body, target

    shape = model.shape_default.copy()
    rest = model.rest(shape)
    offsets = np.zeros_like(rest.vertices)
    offsets[:, 2] = 0.01 * np.sin(rest.vertices[:, 1] * 7.0)  # up to 1 cm, any smooth field
    rgb = np.full((64, 64, 3), 128, dtype=np.uint8)
    arm = target.apply_target_body(bpy.context, shape, rgb, summary="test", offsets=offsets)
    mesh = arm.doasido.mesh
    np.testing.assert_allclose(_coordinates(mesh), rest.vertices + offsets, atol=1e-6)
    np.testing.assert_allclose(body.offsets_of(arm), offsets, atol=1e-7)

    arm.doasido.weight = 0.8  # a slider: the body is rebuilt with the same offsets on the new shape
    new_rest = model.rest(body.shape_of(arm))
    assert not np.allclose(new_rest.vertices, rest.vertices, atol=1e-3)
    np.testing.assert_allclose(_coordinates(mesh), new_rest.vertices + offsets, atol=1e-6)

    body.set_offsets(arm, None)  # removed: back to the plain shape
    assert body.offsets_of(arm) is None
    np.testing.assert_allclose(_coordinates(mesh), new_rest.vertices, atol=1e-6)


def test_target_body_without_offsets_has_no_attribute(doasido, model):
    from doasido.doasido_addon.scene import body, target

    shape = model.shape_default.copy()
    rgb = np.full((64, 64, 3), 128, dtype=np.uint8)
    arm = target.apply_target_body(bpy.context, shape, rgb, summary="test")
    assert body.offsets_of(arm) is None
    np.testing.assert_allclose(_coordinates(arm.doasido.mesh), model.rest(shape).vertices, atol=1e-6)
