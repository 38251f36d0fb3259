"""Retargeting in the scene: contact empties, reading the source motion, writing the target's Action.

A contact is an Empty (``Object.doasido.role == "CONTACT"``) whose ``Object.doasido.contact`` group says
which target joint it holds, over which scene frames, how strongly and of what kind. Its world location
(animated for "moving" contacts) is where that joint must be. The solver (``solvers.retarget.spacetime``)
works in
the source armature's space; the target armature takes the source's object transform, so the empties'
world positions map into that space through the source's ``matrix_world``.
"""

import time
from dataclasses import dataclass

import bpy
import numpy as np
from bpy_extras import anim_utils
from mathutils import Matrix

from ...solvers.body.skeleton import JOINT_NAMES
from ...solvers.errors import SceneError
from . import body, bridge
from .mocap import animated_range

CONTACT_COLLECTION = "doasido Contacts"
KIND_TO_SOLVER = {"FIXED": "fixed", "MOVING": "moving", "FLOOR": "fixed"}
# Floor contacts become fixed points in the armature's space: the empty sits where the planted joint is,
# on a floor that need not be level in that space (an estimated camera's body frame is tilted).


def contacts_of(scene, target=None):
    """The contact empties of a scene (optionally only those of one target body), sorted by name."""
    out = [o for o in scene.objects if o.type == "EMPTY" and o.doasido.role == "CONTACT"]
    if target is not None:
        out = [o for o in out if o.doasido.contact.body in (None, target)]
    return sorted(out, key=lambda o: o.name)


def _collection(scene):
    coll = bpy.data.collections.get(CONTACT_COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(CONTACT_COLLECTION)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def add_contact(scene, target, joint, frame_start, frame_end, location, *, kind="FIXED", weight=100.0):
    """Create one contact empty at a world location.

    Args:
        scene: the scene to link it into (collection "doasido Contacts").
        target: the target body armature it belongs to.
        joint: SMPL joint name.
        frame_start: first scene frame, inclusive.
        frame_end: last scene frame, inclusive.
        location: (3,) world position, metres.
        kind: "FIXED", "MOVING" or "FLOOR".
        weight: constraint weight (the solver's w_c).

    Returns:
        the Empty.
    """
    if joint not in JOINT_NAMES:
        raise SceneError(f"unknown joint '{joint}'; available: {', '.join(JOINT_NAMES)}")
    if frame_end < frame_start:
        raise SceneError(f"contact frames {frame_start}-{frame_end}: the end is before the start")
    ob = bpy.data.objects.new(f"Contact {joint} {frame_start}-{frame_end}", None)
    ob.empty_display_type = "SPHERE" if kind != "MOVING" else "ARROWS"
    ob.empty_display_size = 0.04
    ob.location = tuple(float(v) for v in location)
    ob.show_in_front = True
    d = ob.doasido
    d.role = "CONTACT"
    c = d.contact
    c.joint = joint
    c.kind = kind
    c.frame_start = int(frame_start)
    c.frame_end = int(frame_end)
    c.weight = float(weight)
    c.body = target
    _collection(scene).objects.link(ob)
    return ob


def remove_contacts(objects):
    """Delete contact empties."""
    for ob in list(objects):
        bpy.data.objects.remove(ob, do_unlink=True)


def read_motion(arm, frame_start, frame_end):
    """A body armature's keyed motion, evaluated from its Action at whole frames.

    Returns:
        pose (F, 24, 3) radians, trans (F, 3) metres (armature space).

    Raises:
        SceneError: no Action, or a bone channel is missing.
    """
    from ...solvers.body.kinematics import quaternion_to_rotvec

    ad = arm.animation_data
    if ad is None or ad.action is None:
        raise SceneError(f"body '{arm.name}' has no motion: estimate or import one first")
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    if bag is None:
        raise SceneError(f"the Action of '{arm.name}' has no channels for it")
    frames = np.arange(frame_start, frame_end + 1, dtype=np.float64)
    quats = np.zeros((frames.size, len(JOINT_NAMES), 4))
    quats[..., 0] = 1.0
    trans = np.zeros((frames.size, 3))
    curves = {(fc.data_path, fc.array_index): fc for fc in bag.fcurves}
    for j, name in enumerate(JOINT_NAMES):
        for c in range(4):
            fc = curves.get((bridge.ROT_PATH.format(name), c))
            if fc is not None:
                quats[:, j, c] = [fc.evaluate(f) for f in frames]
    for c in range(3):
        fc = curves.get((bridge.LOC_PATH.format(JOINT_NAMES[0]), c))
        if fc is not None:
            trans[:, c] = [fc.evaluate(f) for f in frames]
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    return quaternion_to_rotvec(quats), trans


def _world_positions(ob, frames, scene):
    if ob.animation_data is None or ob.animation_data.action is None:
        return np.tile(np.array(ob.matrix_world.translation), (len(frames), 1))
    current = scene.frame_current
    out = np.empty((len(frames), 3))
    try:
        for k, f in enumerate(frames):
            scene.frame_set(int(f))
            out[k] = np.array(ob.matrix_world.translation)
    finally:
        scene.frame_set(current)
    return out


def constraints_from_empties(scene, source, target, frame_start, frame_end, *, conflict_m=0.05):
    """Solver constraints from the target's contact empties (clip frame 0 = ``frame_start``).

    Returns:
        (constraints, empties) in matching order.

    Raises:
        SceneError: naming the empty: no joint, frames outside the motion, or two contacts holding one joint
            at one frame more than ``conflict_m`` apart.
    """
    from ...solvers.retarget.constraint import Constraint

    bpy.context.view_layer.update()  # new or moved empties: bring matrix_world up to date
    inv = np.linalg.inv(np.array(source.matrix_world))
    out, used, targets = [], [], {}
    for ob in contacts_of(scene, target):
        c = ob.doasido.contact
        if c.joint not in JOINT_NAMES:
            raise SceneError(f"contact '{ob.name}' has no joint: pick one in its Contact settings")
        lo, hi = c.frame_start, c.frame_end
        if hi < lo:
            raise SceneError(f"contact '{ob.name}': end frame {hi} is before start frame {lo}")
        if lo < frame_start or hi > frame_end:
            raise SceneError(
                f"contact '{ob.name}': frames {lo}-{hi} are outside the motion's frames "
                f"{frame_start}-{frame_end}; move them inside"
            )
        kind = KIND_TO_SOLVER[c.kind]
        if kind == "moving":
            world = _world_positions(ob, range(lo, hi + 1), scene)
        else:
            world = np.tile(np.array(ob.matrix_world.translation), (hi - lo + 1, 1))
        local = world @ inv[:3, :3].T + inv[:3, 3]
        for k, f in enumerate(range(lo, hi + 1)):
            other = targets.get((c.joint, f))
            gap = np.linalg.norm(other[1] - world[k]) if other is not None else 0.0
            if other is not None and gap > conflict_m:
                raise SceneError(
                    f"contacts '{other[0]}' and '{ob.name}' hold {c.joint} at frame {f} "
                    f"{100 * gap:.0f} cm apart: remove one or change its frames"
                )
            targets[(c.joint, f)] = (ob.name, world[k])
        pos = local if kind == "moving" else local[0]
        out.append(
            Constraint(
                kind, c.joint, lo - frame_start, hi - frame_start, weight=float(c.weight), position=pos
            )
        )
        used.append(ob)
    return out, used


@dataclass(frozen=True)
class RetargetRun:
    """What one Retarget did.

    Attributes:
        action: the new Action on the target.
        result: the solver's RetargetResult.
        contacts: the empties used, in the result's constraint order.
        seconds: wall time of read + solve + write.
    """

    action: object
    result: object
    contacts: tuple
    seconds: float


#: A contact whose joint stays farther than this from its empty (metres, worst frame) is reported as
#: not met: out of the target's reach, or fighting another contact.
CONTACT_MISSED_M = 0.10


def missed_contacts(run, tolerance_m=CONTACT_MISSED_M):
    """One line per contact of a :class:`RetargetRun` that the solve could not meet.

    Returns:
        Messages naming the empty, its joint and frames, and the miss in mm, with the fix; empty when
        every contact is within ``tolerance_m``.
    """
    out = []
    for ob, r in zip(run.contacts, run.result.constraint_residuals, strict=True):
        if r.max_m > tolerance_m:
            c = ob.doasido.contact
            out.append(
                f"contact '{ob.name}' ({c.joint}, frames {c.frame_start}-{c.frame_end}) is missed by up to "
                f"{1000 * r.max_m:.0f} mm: out of the target's reach, or pulled away by another contact; "
                "move the empty or delete it"
            )
    return out


def retarget(context, source, target, *, settings=None, grounding=False):
    """Solve eq. 6 for the target from the source's motion and the target's contacts; key the result.

    The target's previous retargeted Action (if any) is replaced; the target takes the source's object
    transform. On failure nothing in the scene changes. ``grounding`` (the foot-lock preset) also keeps the
    feet from sinking below the source's floor level (``solvers.retarget.spacetime.retarget_grounded``; the
    floor is
    the scaled source's lowest foot joint, level in the body's space).

    Raises:
        SceneError: missing motion or bodies that are not doasido bodies.
        SolverInputError: from the solver (bad contacts).
    """
    from ...solvers.body.poses import Motion
    from ...solvers.retarget.spacetime import retarget_grounded, retarget_motion

    t0 = time.perf_counter()
    _check_bodies(source, target)
    lo, hi = animated_range(source)
    if hi <= lo:
        raise SceneError(f"source '{source.name}' has a motion of one frame: nothing to retarget")
    pose, trans = read_motion(source, lo, hi)
    scene = context.scene
    constraints, used = constraints_from_empties(scene, source, target, lo, hi)
    model = body.get_model(context)
    src_rest = model.rest(body.shape_of(source)).joints
    tgt_rest = model.rest(body.shape_of(target)).joints
    fps = scene.render.fps / scene.render.fps_base
    solve = retarget_grounded if grounding else retarget_motion
    res = solve(src_rest, pose, trans, tgt_rest, fps, constraints, settings)
    old = target.animation_data.action if target.animation_data else None
    old_matrix = target.matrix_world.copy()
    try:
        target.matrix_world = Matrix(np.array(source.matrix_world).tolist())
        action = body.apply_motion(
            target, Motion(res.pose, res.trans, fps), frame_start=lo, action_name=f"{target.name} retargeted"
        )
    except BaseException:
        target.matrix_world = old_matrix
        raise
    if old is not None and old.users == 0:
        bpy.data.actions.remove(old)
    for ob, r in zip(used, res.constraint_residuals, strict=True):
        ob.doasido.contact.residual_mm = 1000.0 * float(r.mean_m)
    return RetargetRun(action, res, tuple(used), time.perf_counter() - t0)


def _check_bodies(source, target):
    for role, ob in (("source", source), ("target", target)):
        if ob is None or body.body_of(ob) is not ob:
            name = "nothing" if ob is None else f"'{ob.name}'"
            raise SceneError(
                f"the {role} is {name}, not a doasido body (it has no shape): pick a body made by Add Body, "
                "Import BVH or Estimate Motion"
            )
    if source == target:
        raise SceneError(f"'{target.name}' is both source and target: pick another Target body")


def detect_contacts(context, source, target, *, mode="auto", replace=True, levels=None, smooth_frames=0.0):
    """Create contact empties for the source motion's foot and hand contacts (for review).

    Positions are the source joints' over the contact, scaled onto the target like the solver's warm start
    (so a shorter target plants its feet where its own shorter steps land).

    Args:
        context: Blender context.
        source: the source body's armature.
        target: the target body's armature (the contacts are its).
        mode: foot-lock preset: "auto", "always", "never" or "grounding".
        replace: remove the target's earlier contact empties first.
        levels: the surfaces the source stands on (``solvers.retarget.support.support_levels`` on the world
        foot
            joints, frames from the motion's first keyed frame), or None for one floor at z = 0 ("auto":
            estimated). Each level's foot contacts are detected against its own height and kept where
            the contact lies on that level's frames (a man on a box, then on the ground).
        smooth_frames: Gaussian sigma, frames, applied to the trajectory before detection (monocular
            estimates jitter; 0 for none).

    Returns:
        the new empties.
    """
    from ...solvers.body.kinematics import forward_kinematics
    from ...solvers.body.skeleton import PARENTS
    from ...solvers.retarget.contacts import detect_contacts as detect
    from ...solvers.retarget.spacetime import leg_length, scaled_source_joints

    _check_bodies(source, target)
    lo, hi = animated_range(source)
    if hi <= lo:
        raise SceneError(f"source '{source.name}' has a motion of one frame: no contacts to detect")
    pose, trans = read_motion(source, lo, hi)
    model = body.get_model(context)
    src_rest = model.rest(body.shape_of(source)).joints
    tgt_rest = model.rest(body.shape_of(target)).joints
    fps = context.scene.render.fps / context.scene.render.fps_base
    mw = np.array(source.matrix_world)
    # Detect in world space (Z up, the floor at z = 0 after Estimate Motion / Import BVH).
    fk = forward_kinematics(PARENTS, src_rest, pose, trans)
    world = fk.joints @ mw[:3, :3].T + mw[:3, 3]
    if smooth_frames > 0 and world.shape[0] > 2:
        from scipy.ndimage import gaussian_filter1d

        world = gaussian_filter1d(world, float(smooth_frames), axis=0, mode="nearest")
    if levels is None:
        found = detect(world, fps, mode=mode, up="z", floor_height=0.0 if mode != "auto" else None)
    else:
        found = []
        for lv in levels:
            # This surface as the floor z = 0; the frames on other surfaces lifted far away (never low).
            on = np.asarray(lv.frames, dtype=bool)
            w = world.copy()
            w[:, :, 2] -= float(lv.height)
            w[~on, :, 2] += 100.0
            found += [
                c
                for c in detect(w, fps, mode=mode, up="z", floor_height=0.0, hands=False)
                if on[c.start : c.end + 1].all()
            ]
        found += list(detect(world, fps, mode="never", up="z", floor_height=0.0))  # the hands, any surface
        found.sort(key=lambda c: (c.start, c.joint))
    scaled = scaled_source_joints(src_rest, pose, trans, leg_length(tgt_rest) / leg_length(src_rest))
    scaled_world = scaled @ mw[:3, :3].T + mw[:3, 3]
    if replace:
        remove_contacts(contacts_of(context.scene, target))
    made = []
    for c in found:
        if c.kind == "ground":
            continue  # grounding keeps feet above the floor only: no planted spot to review
        spot = scaled_world[c.start : c.end + 1, c.joint].mean(axis=0)
        kind = "FLOOR" if c.kind == "floor" else "FIXED"
        weight = 100.0 * max(float(c.weight), 0.1)
        name = JOINT_NAMES[c.joint]
        made.append(
            add_contact(context.scene, target, name, lo + c.start, lo + c.end, spot, kind=kind, weight=weight)
        )
    return made


def contacts_from_json(scene, target, path):
    """Create contact empties from a JSON file (world coordinates, scene frames).

    Format: ``{"contacts": [{"joint": "left_hand", "start": 20, "end": 26, "kind": "fixed", "weight": 100,
    "position": [x, y, z]}, …]}``; kind "fixed" / "floor" take ``position``, "moving" takes ``positions``
    (one [x, y, z] per frame start..end, keyed on the empty). A bare list is accepted too.

    Returns:
        the new empties (none are created when any entry is bad).

    Raises:
        SolverInputError: unreadable file or a bad entry (names the entry and the field).
    """
    import json
    from pathlib import Path

    from ...solvers.errors import SolverInputError

    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SolverInputError(f"cannot read contacts from {p}: {err}") from None
    items = data.get("contacts") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise SolverInputError(f'{p}: expected a list of contacts or {{"contacts": [...]}}')
    parsed = []
    for i, c in enumerate(items):
        where = f"{p.name}: contact {i}"
        if not isinstance(c, dict):
            raise SolverInputError(f"{where}: expected an object with joint, start, end, kind, position")
        kind = str(c.get("kind", "fixed")).upper()
        if kind not in KIND_TO_SOLVER:
            raise SolverInputError(
                f"{where}: unknown kind {c.get('kind')!r}; available: fixed, moving, floor"
            )
        joint = c.get("joint")
        if joint not in JOINT_NAMES:
            raise SolverInputError(f"{where}: unknown joint {joint!r}; available: {', '.join(JOINT_NAMES)}")
        try:
            start, end = int(c["start"]), int(c["end"])
            weight = float(c.get("weight", 100.0))
            key = "positions" if kind == "MOVING" else "position"
            pos = np.asarray(c[key], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as err:
            raise SolverInputError(f"{where}: missing or bad field ({err})") from None
        want = (end - start + 1, 3) if kind == "MOVING" else (3,)
        if end < start:
            raise SolverInputError(f"{where}: start {start} is after end {end}; give start <= end")
        if not (weight > 0 and np.isfinite(weight)):
            raise SolverInputError(f"{where}: weight {weight} must be a finite number > 0 (e.g. 100)")
        if pos.shape != want:
            form = "one [x, y, z] per frame start..end" if kind == "MOVING" else "[x, y, z]"
            raise SolverInputError(f"{where}: {key} must be {form} (shape {want}), got shape {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise SolverInputError(f"{where}: {key} is not finite (NaN or infinity): give metres, world Z up")
        parsed.append((joint, start, end, kind, weight, pos))
    made = []
    for joint, start, end, kind, weight, pos in parsed:
        first = pos[0] if kind == "MOVING" else pos
        ob = add_contact(scene, target, joint, start, end, first, kind=kind, weight=weight)
        if kind == "MOVING":
            for k, f in enumerate(range(start, end + 1)):
                ob.location = tuple(pos[k])
                ob.keyframe_insert("location", frame=f)
        made.append(ob)
    return made
