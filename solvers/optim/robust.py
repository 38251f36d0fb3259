"""Robust losses on squared errors: the Cauchy loss and its IRLS weights.

No bpy. With ``s = e²`` a squared error and c the scale (same unit as e), the Cauchy loss is
``ρ(s) = c² log(1 + s / c²)`` and its IRLS weight ``ρ'(s) = 1 / (1 + s / c²)``.
"""

from __future__ import annotations

import numpy as np

from ..arrays import FloatArray


def cauchy_weights(sq_error: FloatArray, scale: float) -> FloatArray:
    """IRLS weights ``1 / (1 + s / c²)`` of squared errors.

    Args:
        sq_error: (...) float64 squared errors s, in the unit of c².
        scale: c > 0.

    Returns:
        (...) float64 in (0, 1].
    """
    out: FloatArray = 1.0 / (1.0 + sq_error / scale**2)
    return out


def cauchy_loss(weight_sq: FloatArray | float, sq_error: FloatArray, scale: float) -> FloatArray:
    """Weighted Cauchy loss ``w² c² log(1 + s / c²)`` per entry (evaluated in that order).

    Args:
        weight_sq: (...) float64 or scalar, the squared residual scale w² of each entry.
        sq_error: (...) float64 squared errors s.
        scale: c > 0.

    Returns:
        (...) float64, ``ρ(s)`` times w²; sum it and halve it for a cost.
    """
    out: FloatArray = weight_sq * scale**2 * np.log1p(sq_error / scale**2)
    return out
