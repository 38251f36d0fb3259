"""The numpy array type aliases of the solvers' signatures (dtype only; shapes are in docstrings)."""

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]
Int32Array = npt.NDArray[np.int32]
Int64Array = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]

__all__ = ["BoolArray", "Float32Array", "FloatArray", "Int32Array", "Int64Array", "IntArray", "UInt8Array"]
