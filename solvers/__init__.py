"""doasido's numerical core: body models, kinematics and (later) estimation and retargeting solvers.

No bpy, mathutils, bmesh or gpu here (a ruff TID251 rule enforces it). Only numpy, scipy, opencv,
onnxruntime and trimesh. Modules use internal relative imports only, so this package imports both as
``bl_ext.user_default.doasido.solvers`` inside Blender and as plain ``solvers`` under pytest.

Conventions used throughout:
    * Body space: right-handed, metres, Y up, the body faces +Z, the character's left is +X (SMPL's).
    * Rotations: axis-angle vectors (radians) in the parent joint's frame; quaternions are (w, x, y, z).
    * Arrays document their shape, dtype, unit and frame in the docstring of the function that takes them.
"""
