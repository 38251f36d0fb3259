"""The bpy ⇄ numpy bridge: build meshes and armatures from arrays, write and read animation.

Every transfer uses ``foreach_set`` / ``foreach_get``. Armatures follow the SMPL bone convention:
each bone's head is its joint, it points +Y in armature space and has roll 0, so its rest matrix has
identity rotation and SMPL axis-angle goes straight into ``pose_bone.rotation_quaternion`` (w, x, y, z);
the root translation goes into the root bone's ``location``. Armature space = body space (Y up,
metres); the armature object's ``matrix_world`` is ``T_world_from_body``.

Bones are stored by Blender in hierarchy order, not creation order: always index through
:func:`bone_order`.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import cast

import bpy
import numpy as np

from ...solvers.errors import SceneError, SolverInputError

#: Length of every bone (display only; bones point +Y), metres.
BONE_LENGTH = 0.08
#: F-curve data paths written by :func:`write_motion`.
ROT_PATH = 'pose.bones["{}"].rotation_quaternion'
LOC_PATH = 'pose.bones["{}"].location'


# ------------------------------------------------------------------------------------------ mesh
def build_mesh(name, vertices, polygons, uvs=None):
    """Create a mesh datablock from arrays.

    Args:
        name: datablock name.
        vertices: (V, 3) float, object space.
        polygons: (P, k) int, vertex indices of each polygon (all with k corners).
        uvs: (P, k, 2) float UV of each polygon corner, or None.

    Returns:
        the new ``bpy.types.Mesh``.
    """
    v = np.asarray(vertices, dtype=np.float32)
    p = np.asarray(polygons, dtype=np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(v.shape[0])
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(p.size)
    me.loops.foreach_set("vertex_index", p.ravel())
    me.polygons.add(p.shape[0])
    me.polygons.foreach_set("loop_start", np.arange(0, p.size, p.shape[1], dtype=np.int32))
    if uvs is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.uv.foreach_set("vector", np.asarray(uvs, dtype=np.float32).ravel())
    me.update(calc_edges=True)
    me.validate()
    me.shade_smooth()
    return me


def set_vertex_coordinates(mesh, vertices):
    """Overwrite the rest coordinates of a mesh in place.

    Args:
        mesh: ``bpy.types.Mesh`` with V vertices (not in Edit Mode).
        vertices: (V, 3) float, object space.
    """
    v = np.asarray(vertices, dtype=np.float32)
    if v.shape != (len(mesh.vertices), 3):
        raise SceneError(f"mesh '{mesh.name}' has {len(mesh.vertices)} vertices, got {v.shape[0]} positions")
    if mesh.is_editmode:
        raise SceneError(f"mesh '{mesh.name}' is in Edit Mode: switch to Object Mode first")
    mesh.vertices.foreach_set("co", v.ravel())
    mesh.update()


def get_point_vectors(mesh, name):
    """A per-vertex float-vector attribute of a mesh as (V, 3) float64, or None when it has none.

    Args:
        mesh: ``bpy.types.Mesh``.
        name: attribute name (POINT domain, FLOAT_VECTOR).
    """
    attr = mesh.attributes.get(name)
    if attr is None or attr.domain != "POINT" or attr.data_type != "FLOAT_VECTOR":
        return None
    out = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    attr.data.foreach_get("vector", out)
    return out.reshape(-1, 3).astype(np.float64)


def set_point_vectors(mesh, name, values):
    """Write (or, with None, remove) a per-vertex float-vector attribute of a mesh.

    Args:
        mesh: ``bpy.types.Mesh`` with V vertices.
        name: attribute name (POINT domain, FLOAT_VECTOR).
        values: (V, 3) float, or None to remove the attribute.
    """
    attr = mesh.attributes.get(name)
    if values is None:
        if attr is not None:
            mesh.attributes.remove(attr)
        return
    v = np.asarray(values, dtype=np.float32)
    if v.shape != (len(mesh.vertices), 3):
        raise SceneError(f"mesh '{mesh.name}' has {len(mesh.vertices)} vertices, got {v.shape} vectors")
    if attr is not None and (attr.domain != "POINT" or attr.data_type != "FLOAT_VECTOR"):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        attr = mesh.attributes.new(name, "FLOAT_VECTOR", "POINT")
    attr.data.foreach_set("vector", v.ravel())


def set_vertex_groups(obj, names, weights):
    """Create one vertex group per joint and fill it from a sparse weight matrix.

    Args:
        obj: mesh object.
        names: J group names.
        weights: (V, J) scipy sparse (or dense) weights.
    """
    import scipy.sparse as sp

    w = sp.csc_matrix(weights)
    obj.vertex_groups.clear()
    for j, n in enumerate(names):
        vg = obj.vertex_groups.new(name=n)
        col = w.getcol(j)
        for i, x in zip(col.indices.tolist(), col.data.tolist(), strict=True):
            vg.add((i,), x, "REPLACE")


def read_vertex_weights(obj, names):
    """Read vertex-group weights back as a dense (V, J) float64 array ordered by ``names``."""
    out = np.zeros((len(obj.data.vertices), len(names)))
    col = {obj.vertex_groups[n].index: j for j, n in enumerate(names) if n in obj.vertex_groups}
    for v in obj.data.vertices:
        for g in v.groups:
            j = col.get(g.group)
            if j is not None:
                out[v.index, j] = g.weight
    return out


# -------------------------------------------------------------------------------------- armature
@contextmanager
def _edit_mode(obj):
    """Make ``obj`` active in Edit Mode; restore the previous mode, active object and visibility."""
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = prev_active.mode if prev_active is not None else "OBJECT"
    if prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = obj
    if view_layer.objects.active != obj:  # (the view layer syncs new links lazily; this is after sync)
        view_layer.objects.active = prev_active
        raise SceneError(f"'{obj.name}' is not in the current view layer: link it to a visible collection")
    hidden = obj.hide_get()
    obj.hide_set(False)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        yield obj.data.edit_bones
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        obj.hide_set(hidden)
        view_layer.objects.active = prev_active
        if prev_mode != "OBJECT":
            bpy.ops.object.mode_set(mode=prev_mode)


def bone_order(arm_obj, names):
    """Index of each named bone in Blender's storage order (hierarchy order).

    Raises:
        SceneError: a bone is missing; lists the missing names.
    """
    order = [arm_obj.data.bones.find(n) for n in names]
    missing = [n for n, i in zip(names, order, strict=True) if i < 0]
    if missing:
        raise SceneError(f"armature '{arm_obj.name}' lacks bones: {', '.join(missing)}")
    return np.asarray(order, dtype=np.int64)


def build_armature(name, collection, names, parents, joints):
    """Create an armature object with one +Y bone per joint (SMPL convention).

    Args:
        name: object and datablock name.
        collection: collection to link the object into (must be in the current view layer).
        names: J bone names.
        parents: (J,) int parent index, -1 for the root.
        joints: (J, 3) float, metres, armature (body) space rest joint positions.

    Returns:
        the armature object, in Object Mode, with every pose bone in QUATERNION mode.
    """
    data = bpy.data.armatures.new(name)
    data.display_type = "OCTAHEDRAL"
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    obj.show_in_front = True
    j = np.asarray(joints, dtype=np.float64)
    with _edit_mode(obj) as ebones:
        made = []
        for i, n in enumerate(names):
            eb = ebones.new(n)
            eb.head = j[i]
            eb.tail = j[i] + (0.0, BONE_LENGTH, 0.0)
            eb.roll = 0.0
            eb.use_connect = False
            made.append(eb)
        for i, p in enumerate(parents):
            if p >= 0:
                made[i].parent = made[p]
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def set_rest_joints(arm_obj, names, joints):
    """Move the rest joints (bone heads) of an armature in place, keeping the +Y / roll 0 convention.

    Args:
        arm_obj: armature object.
        names: J bone names.
        joints: (J, 3) float, metres, armature space.
    """
    j = np.asarray(joints, dtype=np.float64)
    bone_order(arm_obj, names)
    with _edit_mode(arm_obj) as ebones:
        for i, n in enumerate(names):
            eb = ebones[n]
            eb.head = j[i]
            eb.tail = j[i] + (0.0, BONE_LENGTH, 0.0)
            eb.roll = 0.0


def read_rest_joints(arm_obj, names):
    """Rest bone heads as (J, 3) float64, metres, armature space."""
    order = bone_order(arm_obj, names)
    buf = np.empty(len(arm_obj.data.bones) * 3, dtype=np.float32)
    arm_obj.data.bones.foreach_get("head_local", buf)
    return buf.reshape(-1, 3)[order].astype(np.float64)


# ------------------------------------------------------------------------------------- animation
def write_motion(
    arm_obj, names, quaternions, root_translation, *, frame_start=1, action_name=None, root=None
):
    """Key a pose sequence onto an armature as a new Blender 5 layered Action (one key per frame).

    Args:
        arm_obj: armature object whose bones follow the SMPL convention.
        names: J bone names, in the order of the quaternion array.
        quaternions: (F, J, 4) float, (w, x, y, z), each bone's rotation in its parent's frame.
        root_translation: (F, 3) float, metres, armature space, written to the root bone's location.
        frame_start: scene frame of the first pose.
        action_name: name of the new Action (default: "<armature> motion").
        root: name of the root bone (default: ``names[0]``).

    Returns:
        the new Action, assigned to the armature (its slot too).
    """
    q = np.asarray(quaternions, dtype=np.float64)
    t = np.asarray(root_translation, dtype=np.float64)
    n_frames = q.shape[0]
    if q.ndim != 3 or q.shape[1:] != (len(names), 4):
        raise SolverInputError(f"quaternions must have shape (F, {len(names)}, 4), got {q.shape}")
    if t.shape != (n_frames, 3):
        raise SolverInputError(f"root translation must have shape ({n_frames}, 3), got {t.shape}")
    if n_frames == 0:
        raise SolverInputError("a motion needs at least one frame")
    bone_order(arm_obj, names)
    act = bpy.data.actions.new(action_name or f"{arm_obj.name} motion")
    slot = act.slots.new(id_type="OBJECT", name=arm_obj.name)
    strip = cast(bpy.types.ActionKeyframeStrip, act.layers.new("Layer").strips.new(type="KEYFRAME"))
    bag = strip.channelbag(slot, ensure=True)
    frames = np.arange(frame_start, frame_start + n_frames, dtype=np.float32)
    co = np.empty(2 * n_frames, dtype=np.float32)
    co[0::2] = frames
    linear = np.ones(n_frames, dtype=np.int32)  # 1 = LINEAR: exact between per-frame keys

    def channel(path, index, group, values):
        fc = bag.fcurves.new(path, index=index, group_name=group)
        fc.keyframe_points.add(n_frames)
        co[1::2] = values
        fc.keyframe_points.foreach_set("co", co)
        fc.keyframe_points.foreach_set("interpolation", linear)
        fc.update()

    for j, n in enumerate(names):
        for c in range(4):
            channel(ROT_PATH.format(n), c, n, q[:, j, c])
    root = root or names[0]
    for c in range(3):
        channel(LOC_PATH.format(root), c, root, t[:, c])
    ad = arm_obj.animation_data or arm_obj.animation_data_create()
    ad.action = act
    ad.action_slot = slot
    return act


def read_pose_matrices(arm_obj, names, frames, scene=None):
    """Evaluated pose-bone matrices per frame (armature space).

    Args:
        arm_obj: armature object.
        names: J bone names.
        frames: F scene frames.
        scene: scene to step (default: the context scene).

    Returns:
        (F, J, 4, 4) float64 row-major matrices; column 3 holds each joint position in metres.
    """
    order = bone_order(arm_obj, names)
    nb = len(arm_obj.pose.bones)
    buf = np.empty(nb * 16, dtype=np.float32)
    out = np.empty((len(frames), len(names), 4, 4))

    def fill(k, ev):
        ev.pose.bones.foreach_get("matrix", buf)
        # foreach_get flattens matrices column by column: transpose to row-major.
        out[k] = buf.reshape(nb, 4, 4).transpose(0, 2, 1)[order]

    _per_frame(arm_obj, frames, scene or bpy.context.scene, fill)
    return out


def read_joints(arm_obj, names, frames, scene=None):
    """Evaluated joint positions (bone heads) per frame, (F, J, 3) float64, metres, armature space."""
    return read_pose_matrices(arm_obj, names, frames, scene)[:, :, :3, 3]


def read_deformed_vertices(mesh_obj, frames, scene=None):
    """Evaluated (deformed) vertex positions per frame, (F, V, 3) float64, metres, mesh object space."""
    n = len(mesh_obj.data.vertices)
    buf = np.empty(n * 3, dtype=np.float32)
    out = np.empty((len(frames), n, 3))

    def fill(k, ev):
        ev.data.vertices.foreach_get("co", buf)
        out[k] = buf.reshape(n, 3)

    _per_frame(mesh_obj, frames, scene or bpy.context.scene, fill)
    return out


def _per_frame(ob, frames, scene, fill):
    """``fill(k, ob evaluated at scene frame frames[k])`` for each k; the scene's frame is restored after."""
    current = scene.frame_current
    try:
        for k, f in enumerate(frames):
            scene.frame_set(int(f))
            fill(k, ob.evaluated_get(bpy.context.evaluated_depsgraph_get()))
    finally:
        scene.frame_set(current)


def matrix_to_numpy(m):
    """A ``mathutils.Matrix`` as a float64 numpy array."""
    return np.array([list(r) for r in m], dtype=np.float64)
