"""Blender scenes for tests/blender (the bpy module and the checkout loaded as ``doasido``)."""


def source_and_target_bodies():
    """A Source body doing the demo motion (36 frames at 24 fps) and a 1.50 m Target 1 m to its side.

    The scene's range and rate follow the motion; both are set as the retarget's source and target.

    Returns:
        (source armature, target armature).
    """
    import bpy
    from doasido.doasido_addon.scene import body
    from doasido.solvers.body.poses import demo_motion

    ctx = bpy.context
    model = body.get_model(ctx)
    src = body.add_body(ctx, model.shape_default, name="Source").armature
    body.apply_motion(src, demo_motion(36, fps=24.0), frame_start=1)
    scene = ctx.scene
    scene.frame_start, scene.frame_end = 1, 36
    scene.render.fps, scene.render.fps_base = 24, 1.0
    short = model.solve_height(1.50, model.shape_default).shape
    tgt = body.add_body(ctx, short, name="Target", location=(1.0, 0.0, 0.0)).armature
    scene.doasido.retarget_source = src
    scene.doasido.retarget_target = tgt
    return src, tgt
