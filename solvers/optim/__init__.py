"""Shared numerical optimisation: one Levenberg-Marquardt core, its linear solvers, robust losses, windows.

No bpy, no body model: the stages (``source.motion_fit``, ``retarget.spacetime_window``, ``target.lm``,
``target.offsets``) describe their problem through the small protocols of :mod:`.lm` and keep their own
residuals and normal equations.

:mod:`.lm` owns :class:`~.lm.SolveStatus` (how a solve ended, one enum for every stage), the
Levenberg-Marquardt loop (Nielsen's damping update, or the fixed rule of the ICP-style target fits) for
one coupled system (:func:`~.lm.levenberg_marquardt`) and for many independent dense blocks at once
(:func:`~.lm.batched_levenberg_marquardt`); :mod:`.linalg` the structured solves of damped normal
equations (local parameters eliminated per frame with a banded Schur complement, block-tridiagonal
Cholesky, a sparse SuperLU solve); :mod:`.robust` the Cauchy loss; :mod:`.windows` the overlapping
windows of a clip and the one stitcher that cross-fades them.
"""
