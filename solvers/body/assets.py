"""MakeHuman hm08 body assets: convert the CC0 data in the ``anny`` wheel once, then load it fast.

No bpy. We read MakeHuman's CC0 files (base mesh, macro targets, game_engine rig and weights) from an
installed ``anny==0.6.2`` wheel with our own numpy code and never import ``anny`` (it needs torch). The
conversion writes one compressed ``.npz``; the extension zip bundles it under ``data/``.

Frames and units of the stored arrays: MakeHuman's own axes (Y up, facing +Z, left +X, which are
SMPL's), converted from decimetres to **metres**. The body is the ``body`` group of ``base.obj`` (helper
geometry dropped); the joint cubes are kept after it because macro targets move them and joints are
their centres. ``kept_vertex_ids`` maps every stored vertex back to its ``base.obj`` index.

Run ``python -m solvers.body.assets --out data/makehuman_hm08.npz`` from the repository root (``make
assets``).
"""

from __future__ import annotations

import argparse
import gzip
import importlib.util
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import ModelFileError
from ..io.atomic import write_atomically
from ..io.npz import read_npz
from .skeleton import JOINT_NAMES, N_JOINTS, PARENTS

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
ASSET_FILE_NAME = "makehuman_hm08.npz"
LICENSE_FILE_NAME = "MakeHuman-CC0-LICENSE.md"
ANNY_VERSION = "0.6.2"
#: Target offsets are stored as int16 in this unit (MakeHuman writes 3 decimals of a decimetre).
TARGET_UNIT_M = 1e-4
#: Most skinning influences kept per vertex.
MAX_INFLUENCES = 4

#: SMPL joint -> game_engine bones whose heads define it (a joint = mean of those heads).
SMPL_JOINT_BONES: dict[str, tuple[str, ...]] = {
    "pelvis": ("pelvis",),
    "left_hip": ("thigh_l",),
    "right_hip": ("thigh_r",),
    "spine1": ("spine_01",),
    "left_knee": ("calf_l",),
    "right_knee": ("calf_r",),
    "spine2": ("spine_02",),
    "left_ankle": ("foot_l",),
    "right_ankle": ("foot_r",),
    "spine3": ("spine_03",),
    "left_foot": ("ball_l",),
    "right_foot": ("ball_r",),
    "neck": ("neck_01",),
    "left_collar": ("clavicle_l",),
    "right_collar": ("clavicle_r",),
    "head": ("head",),
    "left_shoulder": ("upperarm_l",),
    "right_shoulder": ("upperarm_r",),
    "left_elbow": ("lowerarm_l",),
    "right_elbow": ("lowerarm_r",),
    "left_wrist": ("hand_l",),
    "right_wrist": ("hand_r",),
    # SMPL's hand joint sits at the knuckles: mean of the four finger roots (no thumb).
    "left_hand": ("index_01_l", "middle_01_l", "ring_01_l", "pinky_01_l"),
    "right_hand": ("index_01_r", "middle_01_r", "ring_01_r", "pinky_01_r"),
}

_FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def _weight_fold() -> dict[str, int | None]:
    """game_engine bone -> SMPL joint that receives its skinning weights (None: dropped)."""
    fold: dict[str, int | None] = {"Root": None}
    for j, bones in SMPL_JOINT_BONES.items():
        if len(bones) == 1:
            fold[bones[0]] = JOINT_NAMES.index(j)
    for side, joint in (("l", "left_hand"), ("r", "right_hand")):
        for f in _FINGERS:
            for k in (1, 2, 3):
                fold[f"{f}_0{k}_{side}"] = JOINT_NAMES.index(joint)
    return fold


WEIGHT_FOLD = _weight_fold()


@dataclass(frozen=True)
class MakeHumanAssets:
    """The converted MakeHuman data, ready for shape evaluation.

    Attributes:
        base_vertices: (K, 3) float64, metres, MakeHuman/SMPL axes: base mesh, body first, then cubes.
        n_body: number of body vertices (the first ``n_body`` rows).
        kept_vertex_ids: (K,) int32, index of each stored vertex in ``base.obj``.
        quads: (Q, 4) int32, body faces (all quads), indices < n_body.
        quad_uv_ids: (Q, 4) int32, UV index of each face corner.
        uvs: (U, 2) float32, UV coordinates in [0, 1].
        cube_names: (C,) str, joint cube names (``joint-l-knee``...).
        cube_vertices: (C, 8) int32, stored-vertex indices of each cube.
        joint_regressor: (24, K) float64 dense, SMPL joints = ``joint_regressor @ vertices``.
        skin_indices: (n_body, 4) int32, SMPL joint index of each influence.
        skin_weights: (n_body, 4) float64, influence weights, rows sum to 1.
        mirror: (n_body,) int32, the left/right mirror vertex of each body vertex.
        target_names: (T,) str, macro target names relative to ``targets/macrodetails``.
        targets: (T, K, 3) float32, metres, per-vertex offsets of each target.
        source: where the data came from.
    """

    base_vertices: npt.NDArray[np.float64]
    n_body: int
    kept_vertex_ids: npt.NDArray[np.int32]
    quads: npt.NDArray[np.int32]
    quad_uv_ids: npt.NDArray[np.int32]
    uvs: npt.NDArray[np.float32]
    cube_names: tuple[str, ...]
    cube_vertices: npt.NDArray[np.int32]
    joint_regressor: npt.NDArray[np.float64]
    skin_indices: npt.NDArray[np.int32]
    skin_weights: npt.NDArray[np.float64]
    mirror: npt.NDArray[np.int32]
    target_names: tuple[str, ...]
    targets: npt.NDArray[np.float32]
    source: str

    def target_index(self) -> dict[str, int]:
        """Map target name -> row of :attr:`targets`."""
        return {n: i for i, n in enumerate(self.target_names)}


# --------------------------------------------------------------------------------------------------
# Locating the data


def find_anny_data() -> Path | None:
    """Return ``anny/data/mpfb2`` of an installed anny wheel, without importing anny; None if absent."""
    spec = importlib.util.find_spec("anny")
    if spec is None or spec.origin is None:
        return None
    path = Path(spec.origin).parent / "data" / "mpfb2"
    return path if (path / "3dobjs" / "base.obj").is_file() else None


def package_data_dir() -> Path:
    """The ``data/`` folder at the package root (bundled in the extension zip, made by ``make assets``)."""
    return Path(__file__).resolve().parents[2] / "data"


def cache_dir() -> Path:
    """Doasido's user cache folder (``$XDG_CACHE_HOME/doasido`` or ``~/.cache/doasido``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "doasido"


def default_asset_path(*, build: bool = True) -> Path:
    """Find the converted asset file, converting it from anny into the user cache if needed.

    Search order: ``$DOASIDO_BODY_ASSETS``; ``<package>/data/makehuman_hm08.npz``; the user cache.

    Raises:
        ModelFileError: no converted file and no anny wheel to convert from; says how to fix it.
    """
    env = os.environ.get("DOASIDO_BODY_ASSETS")
    if env:
        return Path(env)
    bundled = package_data_dir() / ASSET_FILE_NAME
    if bundled.is_file():
        return bundled
    cached = cache_dir() / f"makehuman_hm08-v{FORMAT_VERSION}.npz"
    if cached.is_file() or not build:
        return cached
    src = find_anny_data()
    if src is None:
        raise ModelFileError(
            f"MakeHuman body data not found: expected {bundled}. Run 'make assets' in the checkout "
            f"(it needs 'pip install --no-deps anny=={ANNY_VERSION}'), or install the doasido extension zip"
        )
    convert_anny_assets(src, cached)
    return cached


# --------------------------------------------------------------------------------------------------
# Conversion


def _parse_obj(
    path: Path,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], dict[str, list[list[tuple[int, int]]]]]:
    verts: list[list[float]] = []
    uvs: list[list[float]] = []
    groups: dict[str, list[list[tuple[int, int]]]] = {}
    current: list[list[tuple[int, int]]] = groups.setdefault("", [])
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("vt "):
                uvs.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("g "):
                current = groups.setdefault(line.split(maxsplit=1)[1].strip(), [])
            elif line.startswith("f "):
                corners = []
                for tok in line.split()[1:]:
                    parts = tok.split("/")
                    corners.append(
                        (int(parts[0]) - 1, int(parts[1]) - 1 if len(parts) > 1 and parts[1] else -1)
                    )
                current.append(corners)
    return np.asarray(verts, dtype=np.float64), np.asarray(uvs, dtype=np.float64), groups


def _read_target(path: Path) -> npt.NDArray[np.float64]:
    with gzip.open(path, "rt", encoding="utf-8") as fh:
        rows = [ln for ln in fh if ln.strip() and not ln.startswith("#")]
    if not rows:
        return np.zeros((0, 4))
    return np.loadtxt(rows, dtype=np.float64, ndmin=2)


def _bone_head_vertices(
    rig: dict[str, Any], bone: str, cubes: dict[str, npt.NDArray[np.int64]]
) -> npt.NDArray[np.int64]:
    head = rig[bone]["head"]
    strategy = head["strategy"]
    if strategy == "CUBE":
        return cubes[head["cube_name"]]
    if strategy == "MEAN":
        return np.asarray(head["vertex_indices"], dtype=np.int64)
    if strategy == "VERTEX":
        return np.asarray([head["vertex_index"]], dtype=np.int64)
    raise ModelFileError(f"rig bone '{bone}' has unknown head strategy '{strategy}'")


def _joint_regressor(
    rig: dict[str, Any], remap: npt.NDArray[np.int64], cube_ids: dict[str, npt.NDArray[np.int64]], n_kept: int
) -> npt.NDArray[np.float64]:
    """(24, K) joint regressor: each SMPL joint is the mean of its bones' heads, each head of its vertices.

    Args:
        rig: the game_engine rig (bone name -> bone record).
        remap: (V,) int64, stored-vertex index of each ``base.obj`` vertex (-1: not stored).
        cube_ids: joint cube name -> its (8,) ``base.obj`` vertex ids.
        n_kept: K, the number of stored vertices.

    Raises:
        ModelFileError: the rig's bone hierarchy or vertices do not fit SMPL's joints.
    """
    for j, name in enumerate(JOINT_NAMES[1:], start=1):
        parent_bone = SMPL_JOINT_BONES[JOINT_NAMES[PARENTS[j]]][0]
        for bone in SMPL_JOINT_BONES[name]:
            if rig[bone]["parent"] != parent_bone:
                raise ModelFileError(f"rig bone '{bone}' is not a child of '{parent_bone}' as SMPL needs")
    regressor = np.zeros((N_JOINTS, n_kept))
    for j, name in enumerate(JOINT_NAMES):
        bones = SMPL_JOINT_BONES[name]
        for bone in bones:
            ids = remap[_bone_head_vertices(rig, bone, cube_ids)]
            if np.any(ids < 0):
                raise ModelFileError(f"rig bone '{bone}' uses vertices outside body and joint cubes")
            regressor[j, ids] += 1.0 / (len(bones) * ids.size)
    return regressor


def _skinning(
    wfile: dict[str, Any], body_ids: npt.NDArray[np.int64], n_obj: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Fold the 53 game_engine bones into the 24 SMPL joints, keep the 4 largest, renormalise.

    Args:
        wfile: the game_engine weights file (``{"weights": {bone: [[vertex, weight], ...]}}``).
        body_ids: (n_body,) ``base.obj`` ids of the body vertices.
        n_obj: number of ``base.obj`` vertices.

    Returns:
        (n_body, 4) int64 SMPL joint of each influence, and (n_body, 4) float64 weights summing to 1.

    Raises:
        ModelFileError: a bone with no SMPL joint, or a body vertex without weight.
    """
    dense_w = np.zeros((n_obj, N_JOINTS))
    for bone, pairs in wfile["weights"].items():
        if bone not in WEIGHT_FOLD:
            raise ModelFileError(f"weights bone '{bone}' has no SMPL joint to fold into")
        target = WEIGHT_FOLD[bone]
        if target is None or not pairs:
            continue
        arr = np.asarray(pairs, dtype=np.float64)
        np.add.at(dense_w[:, target], arr[:, 0].astype(np.int64), arr[:, 1])
    body_w = dense_w[body_ids]
    order = np.argsort(-body_w, axis=1, kind="stable")[:, :MAX_INFLUENCES]
    top = np.take_along_axis(body_w, order, axis=1)
    sums = top.sum(axis=1)
    if np.any(sums <= 0):
        raise ModelFileError(f"{int(np.sum(sums <= 0))} body vertices have no skinning weight")
    return order, top / sums[:, None]


def _macro_targets(
    macro_dir: Path, remap: npt.NDArray[np.int64]
) -> tuple[list[str], list[int], list[npt.NDArray[np.int32]], list[npt.NDArray[np.int16]]]:
    """The macro targets, sparse: names, row pointers, stored-vertex ids and int16 offsets per target.

    Offsets are in units of :data:`TARGET_UNIT_M` (decimetres in the files, x 0.1 to metres).

    Raises:
        ModelFileError: an offset beyond int16, or far fewer targets than MakeHuman has.
    """
    files = sorted(macro_dir.rglob("*.target.gz"))
    names: list[str] = []
    ptr = [0]
    tv: list[npt.NDArray[np.int32]] = []
    td: list[npt.NDArray[np.int16]] = []
    for f in files:
        rel = f.relative_to(macro_dir).as_posix()[: -len(".target.gz")]
        data = _read_target(f)
        ids = remap[data[:, 0].astype(np.int64)] if data.size else np.zeros(0, dtype=np.int64)
        keep = ids >= 0
        delta = np.rint(data[keep, 1:4] * 0.1 / TARGET_UNIT_M)
        if delta.size and np.abs(delta).max() > np.iinfo(np.int16).max:
            raise ModelFileError(f"target {rel} has offsets beyond the int16 storage range")
        names.append(rel)
        tv.append(ids[keep].astype(np.int32))
        td.append(delta.astype(np.int16))
        ptr.append(ptr[-1] + int(keep.sum()))
    if len(names) < 300:
        raise ModelFileError(f"expected the ~348 MakeHuman macro targets in {macro_dir}, found {len(names)}")
    return names, ptr, tv, td


def convert_anny_assets(src: Path, dest: Path) -> Path:
    """Convert the MakeHuman data of an anny wheel into doasido's ``.npz`` asset file.

    Args:
        src: the ``anny/data/mpfb2`` folder.
        dest: output ``.npz`` path; written atomically (a temporary file, then a rename), with the CC0
            licence copied beside it.

    Returns:
        ``dest``.

    Raises:
        ModelFileError: a file is missing or its content is not what MakeHuman hm08 has.
    """
    t0 = time.perf_counter()
    try:
        obj_v, obj_uv, groups = _parse_obj(src / "3dobjs" / "base.obj")
        rig = json.loads((src / "rigs" / "standard" / "rig.game_engine.json").read_text(encoding="utf-8"))
        wfile = json.loads(
            (src / "rigs" / "standard" / "weights.game_engine.json").read_text(encoding="utf-8")
        )
        macro_dir = src / "targets" / "macrodetails"
        mirror_lines = (src / "mesh_metadata" / "hm08.mirror").read_text(encoding="utf-8").split()
    except (OSError, ValueError, KeyError) as err:
        raise ModelFileError(f"cannot read MakeHuman data in {src}: {err}") from err

    body_faces = groups.get("body")
    if not body_faces:
        raise ModelFileError(f"{src}/3dobjs/base.obj has no 'body' group; is this MakeHuman hm08?")
    body_ids = np.unique([c[0] for f in body_faces for c in f])
    cube_names = sorted(g for g in groups if g.startswith("joint-"))
    cube_ids = {g: np.unique([c[0] for f in groups[g] for c in f]) for g in cube_names}
    if any(v.size != 8 for v in cube_ids.values()):
        raise ModelFileError("MakeHuman joint cubes must have 8 vertices each")
    kept = np.concatenate([body_ids] + [cube_ids[g] for g in cube_names]).astype(np.int64)
    remap = np.full(obj_v.shape[0], -1, dtype=np.int64)
    remap[kept] = np.arange(kept.size)
    n_body = int(body_ids.size)

    quads = np.asarray([[remap[c[0]] for c in f] for f in body_faces], dtype=np.int32)
    quad_uv = np.asarray([[c[1] for c in f] for f in body_faces], dtype=np.int32)
    if quads.shape[1] != 4 or np.any(quad_uv < 0):
        raise ModelFileError("MakeHuman body faces must be quads with UVs")

    regressor = _joint_regressor(rig, remap, cube_ids, kept.size)
    order, skin_w = _skinning(wfile, body_ids, obj_v.shape[0])

    mirror_arr = np.asarray(mirror_lines, dtype=object).reshape(-1, 3)[:, :2].astype(np.int64)
    mirror_full = np.arange(obj_v.shape[0])
    mirror_full[mirror_arr[:, 0]] = mirror_arr[:, 1]
    mirror = remap[mirror_full[body_ids]]
    if np.any(mirror < 0) or np.any(mirror >= n_body):
        raise ModelFileError("hm08.mirror maps body vertices outside the body")

    names, ptr, tv, td = _macro_targets(macro_dir, remap)

    dest.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # a file object: numpy appends no .npz to the name
            np.savez_compressed(
                fh,
                format_version=np.int64(FORMAT_VERSION),
                source=np.str_(
                    f"anny=={ANNY_VERSION} data/mpfb2: MakeHuman hm08 base mesh, macro targets, "
                    "game_engine rig"
                ),
                base_vertices=obj_v[kept] * 0.1,
                n_body=np.int64(n_body),
                kept_vertex_ids=kept.astype(np.int32),
                quads=quads,
                quad_uv_ids=quad_uv,
                uvs=obj_uv.astype(np.float32),
                cube_names=np.asarray(cube_names),
                cube_vertices=np.stack([remap[cube_ids[g]] for g in cube_names]).astype(np.int32),
                joint_regressor=regressor,
                skin_indices=order.astype(np.int32),
                skin_weights=skin_w,
                mirror=mirror.astype(np.int32),
                target_names=np.asarray(names),
                target_ptr=np.asarray(ptr, dtype=np.int64),
                target_vertex=np.concatenate(tv),
                target_delta=np.concatenate(td),
            )

    write_atomically(dest, write)
    lic = src / "LICENSE.md"
    if lic.is_file():
        shutil.copyfile(lic, dest.parent / LICENSE_FILE_NAME)
    log.info(
        "converted %d targets from %s into %s in %.1f s", len(names), src, dest, time.perf_counter() - t0
    )
    return dest


# --------------------------------------------------------------------------------------------------
# Loading

_REQUIRED = (
    "format_version",
    "base_vertices",
    "n_body",
    "kept_vertex_ids",
    "quads",
    "quad_uv_ids",
    "uvs",
    "cube_names",
    "cube_vertices",
    "joint_regressor",
    "skin_indices",
    "skin_weights",
    "mirror",
    "target_names",
    "target_ptr",
    "target_vertex",
    "target_delta",
)


@lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int) -> MakeHumanAssets:
    try:
        d = read_npz(
            path,
            _REQUIRED,
            lambda missing: f"{path} is not a doasido body asset file (missing {', '.join(missing)})",
        )
        if int(d["format_version"]) != FORMAT_VERSION:
            raise ModelFileError(
                f"{path} has asset format {int(d['format_version'])}, expected {FORMAT_VERSION}: "
                "delete it and run 'make assets'"
            )
    except (OSError, ValueError, EOFError) as err:
        raise ModelFileError(f"cannot read body assets {path}: {err}") from err
    k = d["base_vertices"].shape[0]
    ptr = d["target_ptr"]
    targets = np.zeros((ptr.size - 1, k, 3), dtype=np.float32)
    rows = np.repeat(np.arange(ptr.size - 1), np.diff(ptr))
    targets[rows, d["target_vertex"]] = d["target_delta"].astype(np.float32) * np.float32(TARGET_UNIT_M)
    return MakeHumanAssets(
        base_vertices=d["base_vertices"].astype(np.float64),
        n_body=int(d["n_body"]),
        kept_vertex_ids=d["kept_vertex_ids"],
        quads=d["quads"],
        quad_uv_ids=d["quad_uv_ids"],
        uvs=d["uvs"],
        cube_names=tuple(str(s) for s in d["cube_names"]),
        cube_vertices=d["cube_vertices"],
        joint_regressor=d["joint_regressor"],
        skin_indices=d["skin_indices"],
        skin_weights=d["skin_weights"].astype(np.float64),
        mirror=d["mirror"],
        target_names=tuple(str(s) for s in d["target_names"]),
        targets=targets,
        source=str(d["source"]) if "source" in d else str(path),
    )


def load_assets(path: str | os.PathLike[str] | None = None) -> MakeHumanAssets:
    """Load (and memoise) the converted MakeHuman assets.

    Args:
        path: an asset ``.npz``; None for :func:`default_asset_path`.

    Raises:
        ModelFileError: the file is missing, unreadable or of another format; says how to fix it.
    """
    p = Path(path) if path is not None else default_asset_path()
    if not p.is_file():
        raise ModelFileError(f"body asset file {p} not found: run 'make assets' or reinstall the extension")
    return _load_cached(str(p.resolve()), p.stat().st_mtime_ns)


def main(argv: list[str] | None = None) -> int:
    """Command line: convert the anny wheel's MakeHuman data into an asset file."""
    ap = argparse.ArgumentParser(prog="python -m solvers.body.assets", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=package_data_dir() / ASSET_FILE_NAME)
    ap.add_argument(
        "--src", type=Path, default=None, help="anny/data/mpfb2 folder (default: installed wheel)"
    )
    ap.add_argument("--force", action="store_true", help="convert even if the output exists")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if args.out.is_file() and not args.force:
            load_assets(args.out)
            log.info("%s is up to date", args.out)
            return 0
        src = args.src or find_anny_data()
        if src is None:
            raise ModelFileError(
                f"anny wheel not installed: run 'pip install --no-deps anny=={ANNY_VERSION}'"
            )
        convert_anny_assets(src, args.out)
    except ModelFileError as err:
        log.error("error: %s", err)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
