"""The target character (paper §3.3): checks, multi-view geometry, shape fit, offsets, texture, face.

:mod:`.checks` judges the target footage before any work; :mod:`.multiview` reads calibrations and
triangulates, :mod:`.label_agreement` settles left/right labels across calibrated views and
:mod:`.label_swaps` within one view. The shape fit: :mod:`.data` (views, settings, results),
:mod:`.prepare` (view checks, frame selection), :mod:`.initial` (the start poses),
:mod:`.silhouette` (rendered masks, contours, distance fields), :mod:`.problem` (residuals and
Jacobians), :mod:`.correspond` (the ICP correspondences), :mod:`.lm` (its solve on the shared
optimiser) and :mod:`.shape` (the driver, :func:`~.shape.fit_target_shape`). Then :mod:`.offsets`
adds per-vertex clothing offsets, :mod:`.uv_layout` lays out the texture, :mod:`.bake_mask` cleans
each frame's mask of background, :mod:`.texture` bakes it, :mod:`.face` fuses the face and chooses it,
and :mod:`.delight` divides the footage's vertical shading out of the texture.
"""
