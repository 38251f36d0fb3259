"""The face step's choice (issue #15): it keeps the candidate face the footage agrees with, the bake included.

Known answers: close-ups of a MakeHuman head rendered with a known texture (``render_texture``), baked back
through the exact meshes, then :func:`solvers.target.face.fuse_face`. Each scenario states which candidate is
truly best (SSIM against the known texture over the observed face texels) and checks that the choice, made
from the observations alone, keeps it or at least never takes one below the bake. Numbers measured when this
was written (2 shared cores, each fuse_face 1-2 s) are in the comments.
"""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.body.camera import R_CAM_FROM_BODY, intrinsics
from solvers.body.raster import render_texture
from solvers.body.skeleton import joint_index
from solvers.errors import SolverInputError
from solvers.quality.ssim import ssim
from solvers.target.face import FaceSettings, fuse_face
from solvers.target.texture import BakeSettings, Observation, bake_texture
from solvers.target.uv_layout import makehuman_uv_layout

TEX = 512
YAWS = (-30, -20, -10, 0, 10, 20, 30, -5, 5)  # degrees, nine close-ups of the face
MANY = tuple(np.linspace(-40.0, 40.0, 24))  # degrees, 24 close-ups


def lettered_texture(seed):
    """(TEX, TEX, 3) uint8: 16 × 16 colour cells with two letters each, blurred (σ 1 then 0.5 texels)."""
    rng = np.random.default_rng(seed)
    n, cell = 16, TEX // 16
    colours = (rng.random((n, n, 3)) * 200 + 30).astype(np.uint8)
    img = np.kron(colours, np.ones((cell, cell, 1), np.uint8))
    for i in range(n):
        for j in range(n):
            text = "".join(rng.choice(list("ABCDEFGHKMNPRSTUVWXYZ0123456789"), 2))
            ink = tuple(int(x) for x in 255 - colours[i, j])
            org = (j * cell + cell // 8, i * cell + cell * 3 // 4)
            cv2.putText(
                img, text, org, cv2.FONT_HERSHEY_SIMPLEX, cell / 60, ink, max(1, cell // 16), cv2.LINE_AA
            )
    return np.ascontiguousarray(cv2.GaussianBlur(cv2.GaussianBlur(img, (0, 0), 1.0), (0, 0), 0.5))


@pytest.fixture(scope="module")
def head(makehuman):
    rest = makehuman.rest()
    layout = makehuman_uv_layout(makehuman, rest, size=TEX)
    posed = makehuman.pose(rest, np.zeros((24, 3)))
    return layout, posed.vertices[0], posed.joints[0, joint_index("head")]


@pytest.fixture(scope="module")
def truth():
    return lettered_texture(seed=1)


def close_ups(
    head, texture, *, yaws=YAWS, shift_px=1.5, blur_px=1.0, noise=0.0, other=(), other_texture=None, seed=0
):
    """256² close-ups of the face at ``yaws`` (degrees), degraded as footage is.

    Each image is shifted by up to ``shift_px`` (a fitted mesh a little off), blurred by ``blur_px`` and
    given Gaussian noise of ``noise`` grey levels.

    ``other``: indices of views rendered with ``other_texture`` instead (the face hidden by something the
    mask does not know about: a hand, hair).
    """
    layout, v, centre = head
    rng = np.random.default_rng(seed)
    out = []
    for i, yaw in enumerate(np.deg2rad(yaws)):
        turn = Rotation.from_rotvec([0.0, yaw, 0.0]).as_matrix()
        v_cam = (v - centre) @ turn.T @ R_CAM_FROM_BODY.T + [0.0, 0.0, 1.0]
        k = intrinsics(256, 256, 0.9 * 256 / 0.33)
        tex = other_texture if i in other else texture
        r = render_texture(v_cam, layout.triangles, layout.triangle_uvs, tex, k, (256, 256), supersample=2)
        move = np.float32(
            [[1, 0, rng.uniform(-shift_px, shift_px)], [0, 1, rng.uniform(-shift_px, shift_px)]]
        )
        img = cv2.warpAffine(
            r.image, move, (256, 256), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        if noise > 0:
            img = np.clip(img + rng.normal(0.0, noise, img.shape), 0, 255).astype(np.uint8)
        out.append(
            Observation(v_cam, k, img, cv2.warpAffine(r.mask, move, (256, 256), flags=cv2.INTER_LINEAR))
        )
    return out


def face_step(head, views, texture, **kw):
    """The bake, fuse_face's result and each candidate's true face SSIM."""
    layout = head[0]
    base = bake_texture(layout, views, settings=BakeSettings(align_iterations=0))
    res = fuse_face(layout, views, base, **kw)
    region = layout.face_mask & base.observed
    images = {
        "bake": base.image,
        "unregistered": res.unregistered,
        "fused": res.fused,
        "enhanced": res.enhanced,
    }
    if res.restored is not None:
        images["restored"] = res.restored
    return base, res, {name: ssim(img, texture, region) for name, img in images.items()}


def test_the_fusion_is_kept_where_it_helps(head, truth):
    """24 noisy views through exact meshes: the fusion of all of them beats the bake's 12 best per texel.

    Offered, the enhancement (which sharpens the noise) is not taken.
    """
    views = close_ups(head, truth, yaws=MANY, shift_px=0.0, blur_px=0.0, noise=16.0)
    _, res, true = face_step(head, views, truth, offer_enhanced=True)
    # measured: bake 0.935, unregistered 0.947, registered 0.949, enhanced 0.847; gain t: 20.9, 29.6, -111
    assert true["fused"] > true["bake"] + 0.01 and true["enhanced"] < true["bake"] - 0.05, true
    assert res.chosen == "fused", (res.scores, res.gain_t)
    np.testing.assert_array_equal(res.image, res.fused)
    assert res.gain_t["fused"] > 2.0 > res.gain_t["enhanced"]


def test_the_bake_is_kept_where_fusion_hurts(head, truth):
    """Three of nine views show another face (something in front of it the mask misses): the bake keeps.

    The bake's robust fusion (Huber) resists those views; the mean fusions (registered or not, enhanced or
    not) take them in.
    """
    views = close_ups(head, truth, other=(1, 4, 6), other_texture=lettered_texture(seed=7))
    base, res, true = face_step(head, views, truth, offer_enhanced=True)
    # measured: bake 0.783, unregistered 0.718, registered 0.725, enhanced 0.733
    assert true["bake"] > max(true["unregistered"], true["fused"], true["enhanced"]) + 0.04, true
    assert res.chosen == "bake", (res.scores, res.gain_t)
    np.testing.assert_array_equal(res.image, base.image)
    assert res.scores["bake"] == max(res.scores.values())


def test_shifted_views_keep_the_bake(head, truth):
    """Views 1.5 px off their meshes, blurred: registration sharpens the face truly; the bake is kept.

    A known limit: judged in the mesh's frame against held-out views that are themselves off by their own
    shift, the sharper registered face does not score higher (held-out views aligned to each candidate first
    would see it, but on bench-target that picks registered faces worse than the bake, BENCHMARKS.md). The
    choice stays on the safe side.
    """
    base, res, true = face_step(head, close_ups(head, truth), truth, offer_enhanced=True)
    # measured: bake 0.880, unregistered 0.879, registered 0.904, enhanced 0.926; gain t -1.4, -0.3, -5.0
    assert true["fused"] > true["bake"] + 0.02, true
    assert res.chosen == "bake", (res.scores, res.gain_t)
    np.testing.assert_array_equal(res.image, base.image)


def test_a_restoration_model_falls_back_to_the_bake_when_it_agrees_worse(tmp_path, head, truth):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    def model(path, node, init=()):
        x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, "h", "w"])
        y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, "h", "w"])
        m = helper.make_model(helper.make_graph([node], "g", [x], [y], initializer=list(init)),
                              opset_imports=[helper.make_opsetid("", 13)])  # fmt: skip
        m.ir_version = 8
        onnx.save(m, str(path))
        return path

    identity = model(tmp_path / "identity.onnx", helper.make_node("Identity", ["x"], ["y"]))
    one = helper.make_tensor("one", TensorProto.FLOAT, [1], [1.0])
    negative = model(tmp_path / "negative.onnx", helper.make_node("Sub", ["one", "x"], ["y"]), [one])
    views = close_ups(head, truth, yaws=MANY, shift_px=0.0, blur_px=0.0, noise=16.0)
    # A model that inverts the colours: its face agrees far worse than the bake's, which is kept.
    base, res, true = face_step(head, views, truth, restore_model_path=negative)
    assert true["restored"] < true["bake"] and res.chosen == "bake", res.scores
    np.testing.assert_array_equal(res.image, base.image)
    # A model that returns its input, with no enhancement before it: the registered fusion, better than the
    # bake, so the user's model stays the choice.
    st = FaceSettings(enhance="none")
    _, res, true = face_step(head, views, truth, settings=st, restore_model_path=identity)
    np.testing.assert_allclose(res.restored, res.fused, atol=1)  # rounded once more
    assert true["restored"] > true["bake"] and res.chosen == "restored", res.scores
    np.testing.assert_array_equal(res.image, res.restored)


def test_choice_off_and_too_few_views(head, truth):
    views = close_ups(head, truth)
    _, res, _ = face_step(head, views, truth, settings=FaceSettings(choose=False))
    assert res.chosen == "fused" and np.array_equal(res.image, res.fused)
    _, res, _ = face_step(head, views, truth, settings=FaceSettings(choose=False), offer_enhanced=True)
    assert res.chosen == "enhanced" and np.array_equal(res.image, res.enhanced)
    # One view: nothing to judge a candidate by without it; the bake is kept and the scores are NaN.
    base, res, _ = face_step(head, views[3:4], truth)
    assert res.chosen == "bake" and np.array_equal(res.image, base.image)
    assert all(np.isnan(v) for v in res.scores.values())
    with pytest.raises(SolverInputError, match="folds must be >= 2"):
        FaceSettings(folds=1).check()
