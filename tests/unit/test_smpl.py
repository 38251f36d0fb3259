"""The user-supplied SMPL .npz model, on a small synthetic file with SMPL's keys."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.body.skeleton import PARENTS
from solvers.body.smpl import SMPL_KEYS, SmplBody
from solvers.errors import ModelFileError, SolverInputError


def _synthetic(rng, n=60, n_betas=4):
    joints = np.zeros((24, 3))
    for j in range(1, 24):
        joints[j] = joints[PARENTS[j]] + rng.normal(0.0, 0.1, 3)
    owner = rng.integers(0, 24, n)
    v_template = joints[owner] + rng.normal(0.0, 0.02, (n, 3))
    weights = rng.random((n, 24)) ** 8
    weights /= weights.sum(axis=1, keepdims=True)
    j_reg = rng.random((24, n))
    j_reg /= j_reg.sum(axis=1, keepdims=True)
    kintree = np.stack([PARENTS, np.arange(24)]).astype(np.uint32)  # the root's -1 wraps to 4294967295
    return {
        "v_template": v_template,
        "shapedirs": rng.normal(0.0, 0.01, (n, 3, n_betas)),
        "posedirs": rng.normal(0.0, 0.001, (n, 3, 207)),
        "J_regressor": j_reg,
        "weights": weights,
        "kintree_table": kintree,
        "f": rng.integers(0, n, (80, 3)).astype(np.uint32),
    }


@pytest.fixture()
def smpl_file(tmp_path):
    rng = np.random.default_rng(11)
    d = _synthetic(rng)
    path = tmp_path / "smpl_synthetic.npz"
    np.savez(path, **d)
    return path, d


def _reference_smpl(d, betas, pose, trans):
    """SMPL written out step by step, one frame, as in the SMPL paper."""
    v = d["v_template"] + d["shapedirs"] @ betas
    j = d["J_regressor"] @ v
    rot = Rotation.from_rotvec(pose).as_matrix()
    v = v + (d["posedirs"].reshape(-1, 207) @ (rot[1:] - np.eye(3)).ravel()).reshape(-1, 3)
    g = []
    for k in range(24):
        m = np.eye(4)
        m[:3, :3] = rot[k]
        m[:3, 3] = j[k] - (j[PARENTS[k]] if k else 0.0)
        g.append(m if k == 0 else g[PARENTS[k]] @ m)
    a = np.stack(g)
    a[:, :3, 3] -= np.einsum("jab,jb->ja", a[:, :3, :3], j)
    blended = np.einsum("vj,jab->vab", d["weights"], a)
    verts = np.einsum("vab,vb->va", blended[:, :3, :3], v) + blended[:, :3, 3] + trans
    joints = np.stack(g)[:, :3, 3] + trans
    return verts, joints


def test_rest_matches_the_smpl_formula(smpl_file):
    path, d = smpl_file
    model = SmplBody(path)
    betas = np.array([0.5, -1.0, 2.0, 0.1])
    rest = model.rest(betas)
    v = d["v_template"] + d["shapedirs"] @ betas
    np.testing.assert_allclose(rest.vertices, v, atol=1e-14)
    np.testing.assert_allclose(rest.joints, d["J_regressor"] @ v, atol=1e-14)
    assert model.shape_names == ("beta_0", "beta_1", "beta_2", "beta_3")
    assert model.faces.dtype == np.int32 and model.faces.shape == (80, 3)


def test_posed_smpl_matches_reference_with_pose_blend_shapes(smpl_file):
    path, d = smpl_file
    model = SmplBody(path)
    rng = np.random.default_rng(12)
    betas = rng.normal(0.0, 1.0, 4)
    pose = rng.normal(0.0, 0.5, (3, 24, 3))
    trans = rng.normal(0.0, 1.0, (3, 3))
    posed = model.pose(model.rest(betas), pose, trans)
    for f in range(3):
        ref_v, ref_j = _reference_smpl(d, betas, pose[f], trans[f])
        np.testing.assert_allclose(posed.vertices[f], ref_v, atol=1e-12)
        np.testing.assert_allclose(posed.joints[f], ref_j, atol=1e-12)


def test_fewer_betas_and_bounds(smpl_file):
    path, _ = smpl_file
    model = SmplBody(path, n_betas=2)
    assert model.rest([1.0, 2.0]).vertices.shape == (60, 3)
    with pytest.raises(SolverInputError, match="needs 2 values"):
        model.rest([1.0, 2.0, 3.0])
    with pytest.raises(SolverInputError, match=r"outside \[-5, 5\]"):
        model.rest([9.0, 0.0])
    with pytest.raises(ModelFileError, match=r"n_betas must be in 1\.\.4"):
        SmplBody(path, n_betas=7)


@pytest.mark.parametrize("key", SMPL_KEYS)
def test_missing_key_names_it(tmp_path, key):
    d = _synthetic(np.random.default_rng(13))
    del d[key]
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(ModelFileError, match=f"missing {key}"):
        SmplBody(tmp_path / "bad.npz")


def test_bad_files_are_model_file_errors(tmp_path):
    d = _synthetic(np.random.default_rng(14))
    with pytest.raises(ModelFileError, match="not found"):
        SmplBody(tmp_path / "absent.npz")
    wrong = dict(d, weights=d["weights"][:, :10])
    np.savez(tmp_path / "wrong.npz", **wrong)
    with pytest.raises(ModelFileError, match="'weights' has shape"):
        SmplBody(tmp_path / "wrong.npz")
    tree = dict(d, kintree_table=np.stack([np.r_[-1, np.zeros(23)], np.arange(24)]))
    np.savez(tmp_path / "tree.npz", **tree)
    with pytest.raises(ModelFileError, match="kintree_table"):
        SmplBody(tmp_path / "tree.npz")
    pickled = dict(d, f=np.array([object()], dtype=object))
    np.savez(tmp_path / "pickled.npz", **pickled)
    with pytest.raises(ModelFileError, match=r"plain \.npz"):
        SmplBody(tmp_path / "pickled.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ModelFileError):
        SmplBody(tmp_path / "junk.npz")
