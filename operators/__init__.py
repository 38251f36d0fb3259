"""Thin operators, one user action each. Registered in this order, unregistered in reverse."""

import bpy

from . import (
    add_body,
    add_contact,
    apply_demo_pose,
    build_target,
    detect_contacts,
    estimate_motion,
    export_motion,
    import_bvh,
    import_video,
    load_overlay,
    open_report,
    reset_body_shape,
    retarget,
    run_all,
    set_body_height,
)

MODULES = (
    add_body,
    set_body_height,
    reset_body_shape,
    apply_demo_pose,
    import_video,
    estimate_motion,
    import_bvh,
    export_motion,
    build_target,
    add_contact,
    detect_contacts,
    retarget,
    run_all,
    open_report,
    load_overlay,
)
#: Every module's ``CLASSES``, in registration order.
CLASSES = tuple(cls for m in MODULES for cls in m.CLASSES)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
