"""Scene building for doasido bodies: add, reshape in place, animate.

A body is an armature object (``Object.doasido.role == 'BODY'``, holding the shape sliders) with a
skinned child mesh. ``T_world_from_body`` on the armature object is a +90° turn about X (body Y up →
world Z up; the body faces world −Y, towards Blender's front view) plus a lift that puts the soles on
the armature's ground (z = 0 when added at the origin).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Vector

from ...solvers.body.body_model import with_offsets
from ...solvers.body.skeleton import JOINT_NAMES, PARENTS
from ...solvers.errors import SceneError
from .. import prefs
from . import bridge

# scipy-backed solvers are imported inside the functions that use them, so that enabling the add-on
# (Blender start-up) stays fast; see BENCHMARKS.md "import to registered".

#: (name, label, description) of each shape slider; order = solvers.body.makehuman.SHAPE_NAMES.
SHAPE_SLIDERS = (
    ("gender", "Gender", "0 female … 1 male"),
    ("age", "Age", "0 = 1 year, 0.1875 = 10, 0.5 = 25, 1 = 90 years"),
    ("muscle", "Muscle", "0 minimum … 0.5 average … 1 maximum muscle tone"),
    ("weight", "Weight", "0 minimum … 0.5 average … 1 maximum body mass"),
    ("height", "Height", "MakeHuman's height macro: 0 shortest … 1 tallest (see Standing Height)"),
    ("proportions", "Proportions", "0 uncommon … 0.5 regular … 1 ideal proportions"),
)
#: Slider names, in the order of solvers.body.makehuman.SHAPE_NAMES (a test checks they agree).
SHAPE_NAMES = tuple(name for name, _label, _desc in SHAPE_SLIDERS)
#: Mesh attribute (POINT, FLOAT_VECTOR; metres, body space) holding a body's kept free-form offsets (the
#: target fit's clothing and hair, solvers.target.offsets). :func:`rebuild_body` adds it to the shaped rest
#: vertices, so the shape sliders keep working: the same per-vertex displacement rides on the new shape.
OFFSETS_ATTRIBUTE = "doasido_offsets"

_suspended = 0
_models: dict = {}


@contextmanager
def suspend_updates():
    """Within this block, shape-slider changes do not rebuild bodies (set several, rebuild once)."""
    global _suspended
    _suspended += 1
    try:
        yield
    finally:
        _suspended -= 1


def updates_suspended():
    """True inside :func:`suspend_updates`."""
    return _suspended > 0


def get_model(context=None):
    """The MakeHuman body model, loaded once per asset file (preferences may point at another file)."""
    p = prefs.get(context)
    path = bpy.path.abspath(p.body_assets) if p is not None and p.body_assets else ""
    model = _models.get(path)
    if model is None:
        from ...solvers.body.assets import load_assets
        from ...solvers.body.makehuman import MakeHumanBody

        model = MakeHumanBody(load_assets(path or None))
        _models[path] = model
    return model


@dataclass(frozen=True)
class BodyObjects:
    """The objects of one body."""

    armature: bpy.types.Object
    mesh: bpy.types.Object


def body_of(obj):
    """The body armature for an armature or mesh of a body, else None."""
    if obj is None or not hasattr(obj, "doasido"):
        return None
    if obj.doasido.role == "BODY":
        return obj
    if obj.doasido.role == "BODY_MESH" and obj.doasido.armature is not None:
        return obj.doasido.armature
    return None


def shape_of(arm):
    """(6,) float64 shape vector from the armature's sliders."""
    return np.array([getattr(arm.doasido, n) for n in SHAPE_NAMES], dtype=np.float64)


def set_shape(arm, shape, *, rebuild=True):
    """Set every slider at once, then rebuild once."""
    with suspend_updates():
        for n, v in zip(SHAPE_NAMES, np.asarray(shape, dtype=np.float64), strict=True):
            setattr(arm.doasido, n, float(v))
    return rebuild_body(arm) if rebuild else None


def _skin_material(name, color):
    mat = bpy.data.materials.new(name)
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
        bsdf.inputs["Roughness"].default_value = 0.6
    mat.diffuse_color = (*color, 1.0)
    return mat


def add_body(context, shape=None, *, name="Body", location=(0.0, 0.0, 0.0), color=(0.8, 0.6, 0.5)):
    """Create a skinned MakeHuman body (mesh with UVs + 24-bone SMPL armature) in the active collection.

    Args:
        context: Blender context.
        shape: (6,) β (see solvers.body.makehuman); None for the default human.
        name: base name of the objects.
        location: world position of the point between the soles, metres.
        color: (3,) linear RGB of the skin material.

    Returns:
        BodyObjects. On any error nothing is left in the scene.
    """
    model = get_model(context)
    rest = model.rest(shape)
    coll = context.collection or context.scene.collection
    created = []
    try:
        arm = bridge.build_armature(name, coll, JOINT_NAMES, PARENTS, rest.joints)
        created += [arm.data, arm]
        arm.rotation_mode = "XYZ"
        arm.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
        arm.location = Vector(location) + Vector((0.0, 0.0, -rest.floor_offset))
        me = bridge.build_mesh(f"{name} mesh", rest.vertices, model.quads, model.quad_uvs)
        created.append(me)
        mesh = bpy.data.objects.new(f"{name} mesh", me)
        created.append(mesh)
        coll.objects.link(mesh)
        mesh.parent = arm
        bridge.set_vertex_groups(mesh, JOINT_NAMES, model.weights)
        mod = mesh.modifiers.new("Armature", "ARMATURE")
        mod.object = arm
        mat = _skin_material(f"{name} skin", color)
        created.append(mat)
        me.materials.append(mat)
        with suspend_updates():
            arm.doasido.role = "BODY"
            for n, v in zip(SHAPE_NAMES, rest.shape, strict=True):
                setattr(arm.doasido, n, float(v))
            arm.doasido.mesh = mesh
            arm.doasido.standing_height = rest.standing_height
            arm["doasido_rest_floor"] = rest.floor_offset
            mesh.doasido.role = "BODY_MESH"
            mesh.doasido.armature = arm
    except BaseException:
        _remove(created)
        raise
    return BodyObjects(armature=arm, mesh=mesh)


def _remove(ids):
    for idb in reversed(ids):
        try:
            if isinstance(idb, bpy.types.Object):
                bpy.data.objects.remove(idb)
            elif isinstance(idb, bpy.types.Mesh):
                bpy.data.meshes.remove(idb)
            elif isinstance(idb, bpy.types.Material):
                bpy.data.materials.remove(idb)
            elif isinstance(idb, bpy.types.Armature):
                bpy.data.armatures.remove(idb)
        except ReferenceError:
            pass


def remove_body(arm):
    """Delete a body's armature, mesh, and their armature, mesh and material datablocks."""
    mesh = arm.doasido.mesh
    ids = [arm.data, arm]
    if mesh is not None:
        ids += [*mesh.data.materials, mesh.data, mesh]
    _remove(ids)


def rebuild_body(arm, context=None):
    """Re-shape a body in place from its sliders: mesh rest coordinates and rest joints.

    Kept free-form offsets (:data:`OFFSETS_ATTRIBUTE`, :func:`set_offsets`) are added to the new rest
    vertices.

    The soles stay on the same ground: the armature moves along its body-space Y by the change of
    the rest floor offset.

    Returns:
        the new RestBody.

    Raises:
        SceneError: the body's mesh is missing or was edited to another vertex count.
    """
    mesh = arm.doasido.mesh
    if mesh is None or mesh.type != "MESH":
        raise SceneError(f"body '{arm.name}' has lost its mesh: delete it and click Add Body again")
    model = get_model(context)
    rest = model.rest(shape_of(arm))
    bridge.set_vertex_coordinates(mesh.data, with_offsets(rest, offsets_of(arm)).vertices)
    bridge.set_rest_joints(arm, JOINT_NAMES, rest.joints)
    old = float(arm.get("doasido_rest_floor", rest.floor_offset))
    arm.location += arm.matrix_basis.to_3x3() @ Vector((0.0, old - rest.floor_offset, 0.0))
    arm["doasido_rest_floor"] = rest.floor_offset
    arm.doasido.standing_height = rest.standing_height
    arm.doasido.status = f"Shape rebuilt: {rest.standing_height:.3f} m"
    return rest


def offsets_of(arm):
    """(V, 3) float64 metres, body space: the body's kept free-form offsets, or None."""
    mesh = arm.doasido.mesh
    if mesh is None or mesh.type != "MESH":
        return None
    return bridge.get_point_vectors(mesh.data, OFFSETS_ATTRIBUTE)


def set_offsets(arm, offsets, context=None):
    """Keep free-form offsets on a body (None removes them) and rebuild it; they survive slider changes.

    Args:
        arm: the body armature.
        offsets: (V, 3) float, metres, body space (added to the shaped rest vertices), or None.
        context: Blender context (for the body model).

    Returns:
        the new RestBody (without the offsets; the mesh carries them).

    Raises:
        SceneError: the body's mesh is missing or has another vertex count.
    """
    mesh = arm.doasido.mesh
    if mesh is None or mesh.type != "MESH":
        raise SceneError(f"body '{arm.name}' has lost its mesh: delete it and click Add Body again")
    bridge.set_point_vectors(mesh.data, OFFSETS_ATTRIBUTE, offsets)
    return rebuild_body(arm, context)


def set_height(arm, height_m, context=None):
    """Solve the height macro of a body for a standing height, then rebuild it.

    Returns:
        solvers.body.makehuman.HeightSolution.
    """
    sol = get_model(context).solve_height(height_m, shape_of(arm))
    set_shape(arm, sol.shape)
    return sol


def apply_motion(arm, motion, *, frame_start=1, action_name=None):
    """Key a solvers.body.poses.Motion onto a body armature (foreach_set bridge); returns the Action."""
    from ...solvers.body.kinematics import rotvec_to_quaternion

    quats = rotvec_to_quaternion(motion.pose)
    return bridge.write_motion(
        arm, JOINT_NAMES, quats, motion.trans, frame_start=frame_start, action_name=action_name
    )
