"""The body: skeleton, kinematics and Jacobians, body models, landmarks, camera, rasteriser.

SMPL-24 topology (:mod:`.skeleton`), forward kinematics and skinning (:mod:`.kinematics`), the point
Jacobians every solver differentiates through (:mod:`.kinematic_jacobian`), the MakeHuman and SMPL body
models and their data (:mod:`.body_model`, :mod:`.makehuman`, :mod:`.smpl`, :mod:`.assets`), the
BlazePose-to-body correspondence (:mod:`.landmarks`), the pinhole camera (:mod:`.camera`), poses and
motions (:mod:`.poses`) and the triangle rasteriser for silhouettes and texture maps (:mod:`.raster`).
"""
