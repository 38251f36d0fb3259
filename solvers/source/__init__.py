"""The source motion (paper §3.2): BlazePose, tracking, the pose pass, eq. 1 and eq. 3, body shape.

:mod:`.pose_models` finds and checks the ONNX weights, :mod:`.blazepose` runs them on one image,
:mod:`.tracking` follows one person, :mod:`.pose_video` is the pass over a clip (:mod:`.pose_frame`
its model work on one frame); :mod:`.motion_problem` is the eq. 1 window problem (residuals and
Jacobians), :mod:`.motion_fit` its solvers, :mod:`.motion_estimation` the whole estimate (windows,
eq. 3 smoothing, the floor), :mod:`.shape_estimation` one body shape from the track's limb lengths.
"""
