"""doasido's numerical core, one subpackage per pipeline stage.

``body`` (skeleton, kinematics, body models, camera), ``io`` (footage, BVH, OpenSim, cache keys,
atomic writes), ``optim`` (the one Levenberg–Marquardt core, windows), ``source`` (BlazePose,
tracking, eq. 1 and eq. 3), ``target`` (the target character), ``retarget`` (contacts, eq. 4–6),
``plate`` (actor removal, lighting, blending), ``quality`` (measures on frames), ``pipeline`` (the
transfer's bpy-free report and records); ``errors`` is the one exception family and ``arrays`` the
array type aliases. Each subpackage's docstring says what it owns.

No bpy, mathutils, bmesh or gpu here (a ruff TID251 rule enforces it). Only numpy, scipy, opencv,
onnxruntime and trimesh. Relative imports never climb above solvers/, so this package imports both
as ``bl_ext.user_default.doasido.solvers`` inside Blender and as plain ``solvers`` under pytest.

Conventions used throughout:
    * Body space: right-handed, metres, Y up, the body faces +Z, the character's left is +X (SMPL's).
    * Rotations: axis-angle vectors (radians) in the parent joint's frame; quaternions are (w, x, y, z).
    * Arrays document their shape, dtype, unit and frame in the docstring of the function that takes them.
"""
