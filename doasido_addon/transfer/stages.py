"""The transfer's stages up to the render: import, estimate, target, contacts, retarget, plate, quality.

Each stage is a generator ``stage(state, context, st)`` over the run's :class:`.transfer_state.TransferState`:
it reads what it needs from the state, writes its results to it, fills its ``StageStatus`` ``st``
(state, summary, numbers) and yields while it works (the heavy numerical work runs in a worker thread,
:meth:`~.transfer_state.TransferState.wait`). The render and encode stages are in :mod:`.transfer_render`.
"""

from __future__ import annotations

import bpy
import numpy as np

from ...solvers.errors import FootageError, SceneError
from ...solvers.pipeline.records import load_npz, read_json, write_image, write_json, write_npz
from ...solvers.pipeline.report import (
    joint_heights_record,
    per_frame_record,
    person_height_px,
    quality_summary,
)
from ...solvers.quality.appearance import appearance_from_record, appearance_record
from ..scene import body
from .keys import estimate_key, target_key
from .state import CancelledError, SourceMotion, drain

#: Gaussian sigma (frames) of the smoothing applied to the source trajectory before contact detection.
CONTACT_SMOOTH_FRAMES = 2.0


# --------------------------------------------------------------------------------------------- import
def import_footage(state, context, st):
    """Decode the source video (footage cache); set the scene's rate, range and Source Camera."""
    from ...solvers.io.video import FootageImport
    from ..scene.footage import setup_scene

    scene = context.scene
    job = FootageImport(state.source)
    it = job.steps()
    while True:
        try:
            next(it)
        except StopIteration:
            break
        state.check_cancel()
        yield state.progress
    info = job.result
    state.footage = info
    same = state.reuse_scene and scene.doasido.source_hash == info.hash and scene.doasido.source_camera
    if same:
        st.state = "cached"
    else:
        setup_scene(scene, info, focal_mm=state.settings.source_focal_mm)
        st.state = "cached" if info.cached else "done"
    state.warnings += list(info.warnings)
    st.numbers = {
        "frames": info.n_frames,
        "size": [info.width, info.height],
        "fps": round(info.fps, 3),
        "decoded_cached": bool(info.cached),
    }
    st.summary = f"{info.path.name}: {info.n_frames} frames, {info.width}x{info.height}, {info.fps:.2f} fps"


# ------------------------------------------------------------------------------------------- estimate
def estimate(state, context, st):
    """The keyed "Source" body: tracking, the eq. 1 fit and eq. 3 smoothing (``estimate/`` cache).

    With ``reuse_scene``, a Source body estimated from the same footage is kept as the artist left it.
    Either way its motion is then read once from its Action (:class:`.transfer_state.SourceMotion`)
    and the lowest surface it stands on is put at z = 0 (:func:`ground`).
    """
    from ..scene import motion

    scene = context.scene
    ref = motion.footage_from_scene(scene)
    key = estimate_key(ref, state.settings)
    path = state.cache_dir / "estimate" / f"{key[:40]}.npz"
    existing = bpy.data.objects.get("Source")
    if (
        state.reuse_scene
        and existing is not None
        and body.body_of(existing) is existing
        and (existing.get("doasido_estimate_key") == key or existing.get("doasido_footage_hash") == ref.hash)
    ):
        state.source_arm = existing
        state.track = yield from state.wait(lambda: _pose_track(state, ref))
        state.source_motion = read_source_motion(existing)
        ground(state, context)
        st.state = "cached"
        st.summary = existing.doasido.status
        st.numbers = source_numbers(state, load_npz(path))
        return
    rec = load_npz(path)
    if rec is None:
        rec = yield from _estimate_motion(state, context, ref, path)
    else:
        st.state = "cached"
        state.track = yield from state.wait(lambda: _pose_track(state, ref))
    n_tracked = int(np.sum(~state.track.lost))
    summary = (
        f"Source motion: {rec['pose'].shape[0]} frames, {n_tracked} tracked, height "
        f"{float(rec['height_m']):.2f} m (estimated), "
        f"reprojection {float(rec['reprojection_rms_px']):.1f} px"
    )
    arm = motion.apply_source_motion(
        context, rec["shape"], rec["pose"], rec["trans"], ref.fps, rec["T_world_from_fit"],
        rec["T_world_from_cam"], summary,
    )  # fmt: skip
    arm["doasido_estimate_key"] = key
    state.source_arm = arm
    state.source_motion = read_source_motion(arm)
    ground(state, context)
    st.summary = summary
    st.numbers = source_numbers(state, rec)
    lost = motion.lost_frame_ranges(state.track.lost)
    if lost:
        state.warnings.append(f"the source person was lost in frames {lost} (the motion is interpolated)")


def _estimate_motion(state, context, ref, path):
    """Run the SourceMotionJob in a worker thread; write its record to ``path``; set ``state.track``."""
    from ..scene import motion

    s = state.settings
    job = motion.source_motion_job(context, ref, body.get_model(context).shape_default, s.pose_model,
                                   pin=s.source_pin, fit_shape=True)  # fmt: skip
    job.cancelled = state.cancelled  # a cancel reaches the tracking loop, not only between steps
    yield from state.wait(lambda: drain(job, state.cancelled), lambda: state.share(job.progress))
    track, est = job.result
    rms = float(np.median([w.reprojection_rms_px for w in est.windows]))
    rec = {
        "shape": job.shape,
        "pose": est.pose,
        "trans": est.trans,
        "T_world_from_fit": est.T_world_from_fit,
        "T_world_from_cam": est.T_world_from_cam,
        "reprojection_rms_px": np.float64(rms),
        "jitter": np.array([est.jitter_before, est.jitter_after]),
        "height_m": np.float64(job.shape_estimate.height_m if job.shape_estimate else np.nan),
        "pose_s": np.float64(job.timings.get("pose_s", 0.0)),
        "fit_s": np.float64(job.timings.get("fit_s", 0.0)),
    }
    write_npz(path, **rec)
    state.track = track
    return rec


def read_source_motion(arm):
    """The Source's motion as its Action holds it (the artist may have edited it): a SourceMotion."""
    from ..scene.mocap import animated_range
    from ..scene.retarget import read_motion

    lo, hi = animated_range(arm)
    pose, trans = read_motion(arm, lo, hi)
    return SourceMotion(pose, trans, lo)


def ground(state, context):
    """Find the surfaces the source stands on; put the lowest at z = 0 (Source body and camera moved).

    Sets ``state.levels`` (lowest first, heights after the shift) and ``state.ground_shift_m``.
    """
    from dataclasses import replace

    from mathutils import Matrix

    from ...solvers.body.kinematics import forward_kinematics
    from ...solvers.body.skeleton import PARENTS, joint_index
    from ...solvers.retarget.contacts import FOOT_JOINTS
    from ...solvers.retarget.support import support_levels

    arm = state.source_arm
    src = state.source_motion
    rest = body.get_model(context).rest(body.shape_of(arm))
    feet = [joint_index(n) for n in FOOT_JOINTS]
    fk = forward_kinematics(PARENTS, rest.joints, src.pose, src.trans)
    mw = np.array(arm.matrix_world)
    world = fk.joints[:, feet] @ mw[:3, :3].T + mw[:3, 3]  # (F, 4, 3) metres, Z up
    offsets = rest.joints[feet, 1] - rest.floor_offset
    fps = context.scene.render.fps / context.scene.render.fps_base
    levels = support_levels(world, fps, up="z", sole_offsets=offsets)
    dz = -levels[0].height
    if abs(dz) > 1e-4:
        shift = Matrix.Translation((0.0, 0.0, dz))
        arm.matrix_world = shift @ arm.matrix_world
        cam = context.scene.doasido.source_camera
        if cam is not None:
            cam.matrix_world = shift @ cam.matrix_world
        levels = tuple(replace(lv, height=lv.height + dz) for lv in levels)
    state.levels = levels
    state.ground_shift_m = dz


def source_numbers(state, rec):
    """The estimate stage's numbers: tracking coverage, who was followed, and the fit's figures."""
    from ...solvers.source.tracking import describe_pin

    track = state.track
    n = int(track.lost.shape[0])
    who = track.person_box()
    pin = state.settings.source_pin
    out = {
        "frames": n,
        "tracked_frames": int(np.sum(~track.lost)),
        "coverage": float(np.mean(~track.lost)),
        # who was followed: the box of the visible keypoints at the first tracked frame (from 1)
        "person_box": None if who is None else [round(v, 1) for v in who[1]],
        "person_box_frame": None if who is None else who[0] + 1,
        "person_pin": None if pin is None else describe_pin(pin),
    }
    if rec is not None:
        out.update(
            height_m=round(float(rec["height_m"]), 4),
            reprojection_rms_px=round(float(rec["reprojection_rms_px"]), 3),
            jitter_before_m_s2=round(float(rec["jitter"][0]), 4),
            jitter_after_m_s2=round(float(rec["jitter"][1]), 4),
        )
    return out


def _pose_track(state, ref):
    from ...solvers.pipeline.pose_pass import pose_track

    return pose_track(ref.frames_dir, ref.n_frames, ref.hash, ref.fps, state.settings.pose_model,
                      pin=state.settings.source_pin, cancelled=state.cancelled)  # fmt: skip


# --------------------------------------------------------------------------------------------- target
def build_target(state, context, st):
    """The "Target" body: shape and texture from the target video(s) (``target/`` cache), or the scene's."""
    from ..scene import target as target_mod

    if not state.targets:
        arm = bpy.data.objects.get(target_mod.TARGET_NAME)
        if arm is None or body.body_of(arm) is not arm:
            raise SceneError("give a target video, or build the Target body first (Target › Build Target)")
        state.target_arm = arm
        st.state = "skipped"
        st.summary = f"the scene's '{arm.name}' body ({arm.doasido.standing_height:.2f} m)"
        st.numbers = {"height_m": round(arm.doasido.standing_height, 4)}
        return
    key = target_key(state.targets, state.settings)
    folder = state.cache_dir / "target" / key[:40]
    existing = bpy.data.objects.get(target_mod.TARGET_NAME)
    if state.reuse_scene and existing is not None and existing.get("doasido_target_key") == key:
        state.target_arm = existing
        st.state = "cached"
        st.summary = existing.doasido.status
        st.numbers = read_json(folder / "target.json") or {}
        state.target_appearance = appearance_from_record(st.numbers.get("appearance"))
        return
    rec = read_json(folder / "target.json")
    tex_path = folder / "texture.png"
    if rec is None or not tex_path.is_file():
        rec = yield from _build_target_record(state, context, folder)
    else:
        st.state = "cached"
    import cv2

    bgr = cv2.imread(str(tex_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FootageError(f"the cached target texture {tex_path} is unreadable: delete {folder}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    summary = (
        f"Target: height {rec['height_m']:.3f} m, silhouette IoU {np.mean(rec['silhouette_iou']):.3f}, "
        f"texture {rgb.shape[0]}² ({100 * (1 - rec['texture_unseen_fraction']):.0f}% seen), "
        f"{len(rec.get('videos_used', state.targets))} of {len(state.targets)} video(s)"
    )
    tex_out = None
    if state.outputs.blend is not None:
        from .blend import texture_path_beside

        tex_out = texture_path_beside(state.outputs.blend)
    arm = target_mod.apply_target_body(context, np.asarray(rec["shape"]), rgb, tex_out, summary)
    arm["doasido_target_key"] = key
    state.target_arm = arm
    state.target_appearance = appearance_from_record(rec.get("appearance"))
    state.warnings += rec.get("warnings", [])
    st.summary = summary
    st.numbers = rec


def _build_target_record(state, context, folder):
    """Run the BuildTargetJob in a worker thread; write its texture and record into ``folder``."""
    import cv2

    from ...solvers.pipeline.target_build import texture_image
    from ..scene import target as target_mod

    s = state.settings
    job = target_mod.build_target_job(
        context, state.targets, height_m=s.target_height_m, calibration=s.calibration,
        pose_model=s.pose_model, texture_size=s.texture_size, pins=s.target_pins,
    )  # fmt: skip
    job.cancelled = state.cancelled  # a cancel reaches the decoding and tracking loops
    yield from state.wait(lambda: drain(job, state.cancelled), lambda: state.share(job.progress))
    build = job.result
    rgb = texture_image(build)
    fit = build.fit
    rec = {
        "shape": [float(v) for v in fit.shape],
        "height_m": round(float(fit.height_m), 4),
        "height_given_m": s.target_height_m,
        "height_source": fit.height_source,
        "silhouette_iou": [round(float(v.silhouette_iou), 4) for v in fit.views],
        "keypoint_rms_px": [round(float(v.keypoint_rms_px), 3) for v in fit.views],
        "frames_fitted": [len(v.frames) for v in fit.views],
        "texture_unseen_fraction": round(float(build.texture.unseen_fraction), 4),
        "face_fused": build.face is not None,
        "face_enhanced": build.face is not None and build.face_enhance,
        "face_chosen": None if build.face is None else build.face.chosen,
        "person_height_px": [person_height_px(t) for t in build.tracks],
        "video_size": [[int(f.width), int(f.height)] for f in build.footage],
        "videos_used": [str(f.path.name) for f in build.footage],
        "warnings": list(build.warnings),
        "timings_s": {k: round(float(v), 3) for k, v in build.timings.items()},
        "appearance": None if build.appearance is None else appearance_record(build.appearance),
        "delight": None
        if build.delight is None
        else {
            "applied": build.delight.applied,
            "explained": round(build.delight.explained, 4),
            "coefficients": [round(c, 4) for c in build.delight.coefficients],
            "gain_range": [round(g, 4) for g in build.delight.gain_range],
        },
    }
    write_image(folder / "texture.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    write_json(folder / "target.json", rec)
    return rec


# ------------------------------------------------------------------------------- contacts, retarget
def contacts(state, context, st):
    """The contact empties: detected from the source, none, the scene's own, or from a JSON file."""
    from ..scene import retarget as rt

    mode = state.settings.contacts
    scene = context.scene
    tgt = state.target_arm
    existing = rt.contacts_of(scene, tgt)
    if mode == "scene" or (state.reuse_scene and existing and mode == "auto"):
        made = existing
        st.state = "cached" if existing else "done"
    elif mode == "none":
        rt.remove_contacts(existing)
        made = []
    elif mode == "auto":
        made = rt.detect_contacts(
            context, state.source_arm, tgt, mode=state.settings.foot_lock, levels=state.levels,
            smooth_frames=CONTACT_SMOOTH_FRAMES,
        )  # fmt: skip
    else:
        rt.remove_contacts(existing)
        made = rt.contacts_from_json(scene, tgt, mode)
    kinds: dict[str, int] = {}
    for ob in made:
        kinds[ob.doasido.contact.kind] = kinds.get(ob.doasido.contact.kind, 0) + 1
    st.numbers = {
        "contacts": len(made),
        "kinds": kinds,
        "mode": mode,
        "support_levels_m": [round(lv.height, 3) for lv in state.levels],
    }
    st.summary = f"{len(made)} contacts ({', '.join(f'{v} {k.lower()}' for k, v in kinds.items()) or 'none'})"
    yield state.progress


def retarget(state, context, st):
    """The eq. 4–6 windowed solve → the Target's Action (``state.run``, ``state.run_first_frame``)."""
    from ..scene import retarget as rt
    from ..scene.mocap import animated_range

    run = rt.retarget(
        context, state.source_arm, state.target_arm, grounding=state.settings.foot_lock == "grounding"
    )
    state.run = run
    state.run_first_frame = animated_range(state.target_arm)[0]
    res = run.result
    n = int(res.pose.shape[0])
    st.numbers = {
        "frames": n,
        "windows": len(res.windows),
        "solve_s": round(res.timings_s.total_s, 3),
        "scale": round(float(res.scale), 4),
    }
    worst = max((1000 * r.max_m for r in res.constraint_residuals), default=0.0)
    missed = rt.missed_contacts(run)
    state.warnings += missed
    st.numbers["contacts_missed"] = len(missed)
    st.summary = (
        f"{n} frames in {res.timings_s.total_s:.1f} s, {len(run.contacts)} contacts, worst {worst:.1f} mm"
        + (f", {len(missed)} NOT MET" if missed else "")
    )
    yield state.progress


# ---------------------------------------------------------------------------------------------- plate
def plate(state, context, st):
    """Actor masks (segmentation ∪ the projected Source body) → the median background plate (cached)."""
    from ...solvers.pipeline.frames import render_size
    from ...solvers.plate.build import PlateOptions
    from ...solvers.plate.masks import actor_masks
    from ...solvers.plate.sequence import PlateSequenceJob

    info = state.footage
    # The plate at the render's size (the compositor then shows it pixel for pixel): a 4K clip
    # rendered at 240p builds a 240p plate, from frames and masks made at that size.
    size = render_size(info.width, info.height, state.settings.render_height)
    full = (info.width, info.height)
    silhouettes = source_silhouettes(state, context)
    masks = actor_masks(state.track.masks, size, extra=silhouettes, footage_size=full)
    job = PlateSequenceJob(info, masks, options=PlateOptions(keep_footage=True), size=size)
    frac = [0.0]

    def build():
        for step in job.steps():
            frac[0] = getattr(step, "fraction", 0.0)
            if state.cancelled.is_set():
                return None
        return job.result

    seq = yield from state.wait(build, lambda: state.share(frac[0]))
    state.plate = seq
    state.warnings += list(seq.warnings)
    st.state = "cached" if seq.cached else "done"
    st.numbers = {
        "seen_fraction": round(seq.seen_fraction, 5),
        "inpainted_fraction": round(seq.inpainted_fraction, 5),
        "size": list(size),
        "camera": seq.camera,
        "cache": str(seq.frames_dir),
    }
    static = seq.camera is None or not seq.camera.get("moving", False)
    st.summary = (
        f"plate: {100 * seq.seen_fraction:.1f}% seen, {100 * seq.inpainted_fraction:.2f}% inpainted, "
        f"camera {'static' if static else 'MOVING (the plate will smear)'}"
    )


def source_silhouettes(state, context):
    """(F, H, W) lazy masks of the Source body projected into the plate (OpenCV camera).

    (W, H) is the plate's size, the render's (``render_size``); the silhouettes are rendered at a
    quarter of the footage's size, or at the plate's when that is smaller.
    """
    from ...solvers.io.video import K_from_focal
    from ...solvers.pipeline.frames import render_size
    from ...solvers.plate.masks import BodySilhouettes

    info = state.footage
    arm = state.source_arm
    src = state.source_motion
    model = body.get_model(context)
    rest = model.rest(body.shape_of(arm))
    cam = context.scene.doasido.source_camera
    t_world_from_cam = np.array(cam.matrix_world) @ np.diag([1.0, -1.0, -1.0, 1.0])
    t_cam_from_fit = np.linalg.inv(t_world_from_cam) @ np.array(arm.matrix_world)
    k = K_from_focal(info.width, info.height, context.scene.doasido.source_focal_mm)
    w, h = render_size(info.width, info.height, state.settings.render_height)
    scale = 0.25
    if (w, h) != (info.width, info.height):
        k = np.diag([w / info.width, h / info.height, 1.0]) @ k  # the footage stretched to (w, h)
        scale = min(1.0, 0.25 * max(info.width, info.height) / max(w, h))
    frames = np.clip(np.arange(info.n_frames) + 1 - src.first_frame, 0, src.pose.shape[0] - 1)
    return BodySilhouettes(
        model, rest, src.pose[frames], src.trans[frames], t_cam_from_fit, k, (w, h), scale=scale
    )


# -------------------------------------------------------------------------------------------- quality
def quality(state, context, st):
    """SSIM, missed detections, limb agreement (a pose pass over the output), residuals, foot skate."""
    if not state.settings.quality:
        st.state = "skipped"
        st.summary = "off"
        return
    frac = [0.0]
    numbers, state.output_poses = yield from state.wait(
        lambda: _quality_numbers(state, frac), lambda: state.share(frac[0])
    )
    motion = _motion_numbers(state, context)
    numbers["per_frame"]["joint_height_m"] = motion.pop("joint_height_m")
    numbers["per_frame"]["support_levels_m"] = [round(float(lv.height), 3) for lv in state.levels]
    numbers.update(motion)
    st.numbers = numbers
    if numbers["limb_agreement_note"]:
        state.warnings.append(
            f"limb agreement: no frame compared, {numbers['limb_agreement_note']} of the output (where "
            "the source person first stands)"
        )
    st.summary = quality_summary(numbers)


def _quality_numbers(state, frac):
    """The image measures of the output frames, and the output's pose pass (worker thread).

    ``frac[0]``: the pose pass's progress. Returns (numbers, ``OutputPoses``).
    """
    import cv2

    from ...solvers.quality.frames import ssim_consecutive
    from ...solvers.quality.limbs import LIMB_NAMES, limb_agreement, output_pose_pass, rescale_pixels
    from ...solvers.source.blazepose import BlazePose
    from ...solvers.source.tracking import Pin, describe_pin

    def frames():
        for p in state.frame_pngs:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise FootageError(f"output frame {p} is unreadable")
            yield img

    ssim = ssim_consecutive(frames())
    model = BlazePose.from_models(state.settings.pose_model)

    def progress(value):
        frac[0] = value

    # One BlazePose pass over the output: each frame on its own (missed detections), and the person
    # at the source person's place followed through the clip (limb agreement).
    track = state.track
    n = len(state.frame_pngs)
    out_size = ssim.size  # the output frames' (width, height): SSIM ran at full size
    who = track.person_box()
    if who is None:
        raise SceneError("the source track has no observed frame: run Estimate Motion again")
    frame, box = who  # the first observed source frame, the box of its visible keypoints
    box = rescale_pixels(np.reshape(box, (2, 2)), track.image_size, out_size).ravel()
    pin = Pin(frame, box=tuple(float(v) for v in box))
    poses = output_pose_pass(
        frames(), model, pin, fps=track.fps, total=n, progress=progress, cancelled=state.cancelled
    )
    if poses is None:
        raise CancelledError()
    missed = poses.missed
    limbs = limb_agreement(
        track.keypoints_2d[:n], track.visibility[:n], ~track.lost[:n],
        rescale_pixels(poses.keypoints, out_size, track.image_size), poses.found,
    )  # fmt: skip
    appearance = output_appearance(state, poses)
    per_frame = per_frame_record(
        ssim.per_pair, missed.per_frame_missing, poses.found, track.lost[:n], limbs.angle_deg, LIMB_NAMES
    )
    return {
        "appearance": appearance,
        "ssim_consecutive_mean": round(float(ssim.mean), 5),
        "ssim_consecutive_min": round(float(ssim.min), 5),
        "ssim_consecutive_argmin_frame": int(ssim.argmin) + 1,
        "missed_detection_rate": round(float(missed.missed_detection_rate), 5),
        "frames_without_person": int(missed.frames_without_person),
        "no_person_rate": round(float(missed.no_person_rate), 5),
        "mean_missing_keypoints": round(float(missed.mean_missing_keypoints), 3),
        "limb_agreement": limbs.as_report(),
        "limb_agreement_pin": describe_pin(pin),
        "limb_agreement_note": poses.note,
        "output_pose_runs": {
            "detector": poses.detector_runs,
            "landmark": poses.landmark_runs,
            "reused": poses.reused_runs,
        },
        "per_frame": per_frame,
    }, poses


def output_appearance(state, poses, max_frames=48):
    """The report's ``appearance``: the character in the output against the source actor and the target.

    The character's pixels are the output frames' where its rendered layer is opaque (``state.fg_pngs``),
    cut into torso and legs at the output pose pass's keypoints (``poses``), as the source actor (its
    BlazePose mask in the source footage) and the target person (in the target footage) were measured
    (``solvers.quality.appearance``). At most ``max_frames`` frames, evenly spread, where the person
    was found. No bpy (a worker thread).

    Returns:
        JSON-able: the issue-#15 keys, ``delta_e_vs_target``, ``goals_met`` and the three measurements.
    """
    import cv2

    from ...solvers.quality.appearance import RegionStats, compare_appearance, no_appearance

    found = np.flatnonzero(poses.found[: len(state.frame_pngs)])
    step = max(1, -(-len(found) // max_frames))
    stats = RegionStats()
    for f in found[::step]:
        frame = cv2.imread(str(state.frame_pngs[f]), cv2.IMREAD_COLOR)
        fg = cv2.imread(str(state.fg_pngs[f]), cv2.IMREAD_UNCHANGED)
        if frame is None or fg is None or fg.ndim != 3 or fg.shape[2] != 4:
            raise FootageError(f"output frame {f + 1} or its character layer is unreadable: run again")
        alpha = np.where(fg[..., 3] >= 250, 255, 0).astype(np.uint8)
        if alpha.shape != frame.shape[:2]:
            alpha = cv2.resize(alpha, (frame.shape[1], frame.shape[0]), interpolation=cv2.INTER_NEAREST)
        stats.add(frame, np.nan_to_num(poses.keypoints[f]), poses.visibility[f], alpha, 1.0)
    output = stats.result()
    source = state.source_appearance if state.source_appearance is not None else no_appearance()
    target = state.target_appearance if state.target_appearance is not None else no_appearance()
    return {
        **compare_appearance(output, source, target).as_full_report(),
        "output": appearance_record(output),
        "source_actor": None if state.source_appearance is None else appearance_record(source),
        "target": None if state.target_appearance is None else appearance_record(target),
    }


def _motion_numbers(state, context):
    """The retargeted motion's contact residuals, foot skate and joint heights (world space, Z up).

    ``joint_height_m``: the ankles' and every constrained joint's height over the output frames, the
    solved motion against the naive start (``solvers.pipeline.report.joint_heights_record``).
    """
    from ...solvers.body.kinematics import forward_kinematics
    from ...solvers.body.skeleton import JOINT_NAMES, PARENTS
    from ...solvers.quality.skate import foot_skate

    res = state.run.result
    model = body.get_model(context)
    rest = model.rest(body.shape_of(state.target_arm)).joints
    fk = forward_kinematics(PARENTS, rest, res.pose, res.trans)
    mw = np.array(state.target_arm.matrix_world)
    world = fk.joints @ mw[:3, :3].T + mw[:3, 3]  # (F, 24, 3) metres, Z up
    contact = np.zeros(world.shape[:2], dtype=bool)
    lo = state.run_first_frame
    residuals = []
    for ob, r in zip(state.run.contacts, res.constraint_residuals, strict=True):
        c = ob.doasido.contact
        j = JOINT_NAMES.index(c.joint)
        if c.kind in ("FIXED", "FLOOR"):
            contact[max(c.frame_start - lo, 0) : max(c.frame_end - lo + 1, 0), j] = True
        residuals.append(
            {
                "name": ob.name,
                "joint": c.joint,
                "kind": c.kind,
                "frames": [c.frame_start, c.frame_end],
                "mean_mm": round(1000 * r.mean_m, 3),
                "max_mm": round(1000 * r.max_m, 3),
            }
        )
    skate = foot_skate(world, contact, up_axis="z")
    constrained = {JOINT_NAMES.index(ob.doasido.contact.joint) for ob in state.run.contacts}
    joints = sorted(constrained | {JOINT_NAMES.index("left_ankle"), JOINT_NAMES.index("right_ankle")})
    naive = _naive_world(state, model, rest, mw)
    n = len(state.frame_pngs)
    frames = np.arange(n) + 1 - lo  # motion frame of each output frame (scene frame 1..n)
    inside = (frames >= 0) & (frames < world.shape[0])

    def heights(w):
        z = np.full((n, len(joints)), np.nan)
        z[inside] = w[frames[inside]][:, joints, 2]
        return z

    names = [JOINT_NAMES[j] for j in joints]
    return {
        "joint_height_m": joint_heights_record(
            heights(world), None if naive is None else heights(naive), names
        ),
        "constraint_residuals": residuals,
        "contact_residual_mean_mm": round(float(np.mean([r["mean_mm"] for r in residuals])), 3)
        if residuals
        else None,
        "contact_residual_max_mm": max((r["max_mm"] for r in residuals), default=None),
        "foot_skate_mm_per_frame": round(float(skate.mean_mm_per_frame), 4),
    }


def _naive_world(state, model, target_rest, mw):
    """(F, 24, 3) world joints (metres, Z up) of the naive start (the source's angles copied), or None.

    None when the Source's motion does not cover the retargeted frames (an artist's own Source body).
    """
    from ...solvers.body.kinematics import forward_kinematics
    from ...solvers.body.skeleton import PARENTS
    from ...solvers.retarget.spacetime import naive_retarget

    sm = state.source_motion
    res = state.run.result
    if sm is None or sm.pose.shape != res.pose.shape:
        return None
    src_rest = model.rest(body.shape_of(state.source_arm)).joints
    naive = naive_retarget(src_rest, sm.pose, sm.trans, target_rest)
    fk = forward_kinematics(PARENTS, target_rest, naive.pose, naive.trans)
    return fk.joints @ mw[:3, :3].T + mw[:3, 3]


__all__ = [
    "CONTACT_SMOOTH_FRAMES",
    "build_target",
    "contacts",
    "estimate",
    "ground",
    "import_footage",
    "plate",
    "quality",
    "read_source_motion",
    "retarget",
    "source_numbers",
    "source_silhouettes",
]
