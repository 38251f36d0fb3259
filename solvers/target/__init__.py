"""The target character (paper §3.3): checks, multi-view geometry, shape fit, offsets, texture, face.

:mod:`.checks` judges the target footage before any work, :mod:`.multiview` reads calibrations and
triangulates, :mod:`.shape` fits one body shape and per-frame poses to keypoints and silhouettes,
:mod:`.offsets` adds per-vertex clothing offsets, :mod:`.texture` bakes the texture and fuses the face.
"""
