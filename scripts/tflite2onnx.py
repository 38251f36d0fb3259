"""Convert the BlazePose ``.tflite`` files to ONNX, with no TensorFlow (dev and build time only).

Needs only the ``tflite`` flatbuffer reader (2.18.0) and ``onnx`` (1.23.2); see
/work/shared/notes/pose-models.md section 5 for the facts this relies on.

Layout: TFLite is NHWC. The ONNX graph keeps the input ``input_1`` NHWC float32 and transposes it to
NCHW once; convolution-like ops run in NCHW (weights re-laid out at conversion time), and every value
that leaves the 4-D world (RESHAPE, graph outputs) is transposed back to NHWC first, so the outputs
have exactly TFLite's shapes and order.

Constants: ``DEQUANTIZE`` (fp16 or affine int8 → fp32) and ``DENSIFY`` (TFLite's sparse-tensor format,
decoded by :func:`densify`) are folded into fp32 initializers.

Covered ops: CONV_2D, DEPTHWISE_CONV_2D, ADD, PAD, MAX_POOL_2D, RESIZE_BILINEAR, RESHAPE, LOGISTIC,
DEQUANTIZE, DENSIFY, CONCATENATION, DEPTH_TO_SPACE, HARD_SWISH, with the fused activations NONE, RELU,
RELU_N1_TO_1, RELU6 and TANH. Anything else raises :class:`ConversionError` naming the op.

The output is deterministic: the same ``.tflite`` gives the same ONNX bytes.

Usage: ``python scripts/tflite2onnx.py IN.tflite OUT.onnx [--outputs NAME,NAME...]``
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

log = logging.getLogger("tflite2onnx")

#: ONNX opset and IR version written (HardSwish needs opset 14; IR 8 loads in every onnxruntime >= 1.10).
OPSET = 17
IR_VERSION = 8
#: Stable output names per model (TFLite output order), and the input name.
INPUT_NAME = "input_1"
DETECTOR_OUTPUTS = ("boxes", "scores")
LANDMARK_OUTPUTS = ("landmarks", "flag", "mask", "heatmap", "world")

NHWC_FROM_NCHW = (0, 2, 3, 1)
NCHW_FROM_NHWC = (0, 3, 1, 2)


class ConversionError(Exception):
    """The model uses something this converter does not handle; the message names it."""


# --------------------------------------------------------------------------------------------------
# DENSIFY: TFLite's sparsity format (tensorflow/lite/schema/schema.fbs, SparsityParameters)


@dataclass(frozen=True)
class DimMetadata:
    """One level of a TFLite sparse tensor, in traversal order.

    Attributes:
        dense_size: size of a DENSE level (ignored for SPARSE_CSR).
        array_segments: (S+1,) int, SPARSE_CSR only: row pointers into ``array_indices``, indexed by the
            position reached in the previous level.
        array_indices: (nnz,) int, SPARSE_CSR only: the coordinate of each stored entry in this level.
    """

    dense_size: int = 0
    array_segments: npt.NDArray[np.int64] | None = None
    array_indices: npt.NDArray[np.int64] | None = None

    @property
    def is_sparse(self) -> bool:
        """True for a SPARSE_CSR level."""
        return self.array_segments is not None


def densify(
    values: npt.ArrayLike,
    dense_shape: Sequence[int],
    traversal_order: Sequence[int],
    block_map: Sequence[int],
    dim_metadata: Sequence[DimMetadata],
) -> npt.NDArray[np.generic]:
    """Decode a TFLite sparse tensor into a dense array (what the DENSIFY op computes).

    The tensor of rank n is viewed as n + k levels: the n original dimensions (divided by their block
    size when blocked) and k block dimensions; ``block_map[j]`` is the original dimension that block
    dimension ``n + j`` splits. ``traversal_order`` lists the n + k levels in storage order, and
    ``dim_metadata[l]`` describes the l-th level of that order. Stored values are visited in
    lexicographic traversal order; a DENSE level enumerates ``0..dense_size-1``, a SPARSE_CSR level
    enumerates ``array_indices[array_segments[p]:array_segments[p+1]]`` where p is the position reached
    in the level above (the flattened index for dense levels, the CSR entry index for sparse ones).

    Args:
        values: (nnz,) the stored values, any dtype (kept).
        dense_shape: the dense tensor's shape, length n.
        traversal_order: length n + k, a permutation of ``0..n+k-1``.
        block_map: length k, original dimension of each block dimension.
        dim_metadata: length n + k, one per traversal level.

    Returns:
        The dense tensor, shape ``dense_shape``, dtype of ``values``; unstored entries are 0.

    Raises:
        ConversionError: inconsistent metadata (wrong lengths, indices out of range, value count).
    """
    vals = np.asarray(values).reshape(-1)
    n, k = len(dense_shape), len(block_map)
    if len(traversal_order) != n + k or len(dim_metadata) != n + k:
        raise ConversionError(
            f"sparse tensor: traversal_order has {len(traversal_order)} levels and dim_metadata "
            f"{len(dim_metadata)}, expected {n + k} (rank {n} + {k} block dims)"
        )
    if sorted(traversal_order) != list(range(n + k)):
        raise ConversionError(f"sparse tensor: traversal_order {list(traversal_order)} is not a permutation")
    block_size = [0] * k
    for level, dim in enumerate(traversal_order):
        if dim >= n:
            if dim_metadata[level].is_sparse:
                raise ConversionError("sparse tensor: block dimensions must be DENSE")
            block_size[dim - n] = int(dim_metadata[level].dense_size)

    # Expand the traversal level by level (vectorised depth-first order).
    pos = np.zeros(1, dtype=np.int64)  # position reached in the previous level
    coords: list[npt.NDArray[np.int64]] = []  # coordinate of each level, per stored entry
    for meta in dim_metadata:
        if not meta.is_sparse:
            size = int(meta.dense_size)
            pos = (pos[:, None] * size + np.arange(size, dtype=np.int64)[None, :]).reshape(-1)
            coords = [np.repeat(c, size) for c in coords]
            coords.append(np.tile(np.arange(size, dtype=np.int64), pos.size // max(size, 1)))
        else:
            seg = np.asarray(meta.array_segments, dtype=np.int64)
            idx = np.asarray(meta.array_indices, dtype=np.int64)
            if pos.size and (pos.max() + 1 >= seg.size):
                raise ConversionError("sparse tensor: array_segments is shorter than the level above")
            starts, stops = seg[pos], seg[pos + 1]
            counts = stops - starts
            if np.any(counts < 0) or (stops.size and stops.max() > idx.size):
                raise ConversionError("sparse tensor: array_segments out of range of array_indices")
            entry = np.concatenate(
                [np.arange(a, b, dtype=np.int64) for a, b in zip(starts, stops, strict=True)]
            )
            coords = [np.repeat(c, counts) for c in coords]
            coords.append(idx[entry] if entry.size else np.zeros(0, dtype=np.int64))
            pos = entry
    if pos.size != vals.size:
        raise ConversionError(
            f"sparse tensor: metadata describes {pos.size} stored values, buffer has {vals.size}"
        )

    orig = [np.zeros(pos.size, dtype=np.int64) for _ in range(n)]
    for level, dim in enumerate(traversal_order):
        if dim < n:
            orig[dim] = coords[level]
    for level, dim in enumerate(traversal_order):
        if dim >= n:
            j = dim - n
            d = block_map[j]
            orig[d] = orig[d] * block_size[j] + coords[level]
    dense = np.zeros(tuple(int(s) for s in dense_shape), dtype=vals.dtype)
    for d in range(n):
        if orig[d].size and (orig[d].min() < 0 or orig[d].max() >= dense_shape[d]):
            raise ConversionError(f"sparse tensor: index out of range in dimension {d}")
    dense[tuple(orig)] = vals
    return dense


# --------------------------------------------------------------------------------------------------
# Reading the flatbuffer


def _tfl() -> tuple[dict[int, str], dict[int, np.dtype[np.generic]]]:
    """Op-code names and tensor dtypes of the tflite schema."""
    from tflite.BuiltinOperator import BuiltinOperator
    from tflite.TensorType import TensorType

    ops = {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}
    np_types = {
        TensorType.FLOAT32: np.dtype(np.float32),
        TensorType.FLOAT16: np.dtype(np.float16),
        TensorType.INT32: np.dtype(np.int32),
        TensorType.INT64: np.dtype(np.int64),
        TensorType.INT8: np.dtype(np.int8),
        TensorType.UINT8: np.dtype(np.uint8),
        TensorType.INT16: np.dtype(np.int16),
    }
    return ops, np_types


def _index_vector(meta: object, which: str) -> npt.NDArray[np.int64]:
    """Decode a SparseIndexVector union (Int32/Uint16/Uint8 vector) of a DimensionMetadata."""
    from tflite.Int32Vector import Int32Vector
    from tflite.SparseIndexVector import SparseIndexVector
    from tflite.Uint8Vector import Uint8Vector
    from tflite.Uint16Vector import Uint16Vector

    kind = getattr(meta, f"{which}Type")()
    table = getattr(meta, which)()
    classes = {
        SparseIndexVector.Int32Vector: Int32Vector,
        SparseIndexVector.Uint16Vector: Uint16Vector,
        SparseIndexVector.Uint8Vector: Uint8Vector,
    }
    if kind not in classes or table is None:
        raise ConversionError(f"sparse tensor: unsupported index vector type {kind} for {which}")
    vec = classes[kind]()
    vec.Init(table.Bytes, table.Pos)
    return np.asarray(vec.ValuesAsNumpy(), dtype=np.int64).reshape(-1)


def _densify_tensor(tensor: object, values: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
    """Dense value of a tflite Tensor with SparsityParameters."""
    from tflite.DimensionType import DimensionType

    sp = tensor.Sparsity()  # type: ignore[attr-defined]
    metas = []
    for level in range(sp.DimMetadataLength()):
        dm = sp.DimMetadata(level)
        if dm.Format() == DimensionType.DENSE:
            metas.append(DimMetadata(dense_size=int(dm.DenseSize())))
        else:
            metas.append(
                DimMetadata(
                    array_segments=_index_vector(dm, "ArraySegments"),
                    array_indices=_index_vector(dm, "ArrayIndices"),
                )
            )
    block_map = [int(x) for x in sp.BlockMapAsNumpy()] if sp.BlockMapLength() else []
    order = [int(x) for x in sp.TraversalOrderAsNumpy()] if sp.TraversalOrderLength() else []
    shape = [int(x) for x in tensor.ShapeAsNumpy()]  # type: ignore[attr-defined]
    return densify(values, shape, order, block_map, metas)


# --------------------------------------------------------------------------------------------------
# The converter


class _Converter:
    """One pass over a single-subgraph TFLite model, building an ONNX graph."""

    def __init__(self, data: bytes, output_names: Sequence[str] | None) -> None:
        import tflite

        self.model = tflite.Model.GetRootAsModel(data, 0)
        if self.model.SubgraphsLength() != 1:
            raise ConversionError(f"expected one subgraph, found {self.model.SubgraphsLength()}")
        self.g = self.model.Subgraphs(0)
        self.op_names, self.np_types = _tfl()
        self.output_names = list(output_names) if output_names else None
        self.nodes: list[object] = []
        self.inits: list[object] = []
        self.consts: dict[int, npt.NDArray[np.generic]] = {}
        # value name in ONNX of each TFLite tensor, and whether it is held as NCHW
        self.values: dict[int, tuple[str, bool]] = {}
        self._transposed: dict[str, str] = {}
        self._scalars: dict[float, str] = {}
        self._n = 0

    # -- helpers ---------------------------------------------------------------------------------

    def fresh(self, hint: str) -> str:
        self._n += 1
        return f"{hint}_{self._n}"

    def node(self, op: str, inputs: Sequence[str], hint: str, **attrs: object) -> str:
        from onnx import helper

        out = self.fresh(hint)
        self.nodes.append(helper.make_node(op, list(inputs), [out], name=out, **attrs))
        return out

    def init(self, array: npt.NDArray[np.generic], hint: str) -> str:
        from onnx import numpy_helper

        name = self.fresh(hint)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def scalar(self, value: float) -> str:
        """A shared float32 scalar initializer (Clip bounds)."""
        if value not in self._scalars:
            self._scalars[value] = self.init(np.float32(value), "k")
        return self._scalars[value]

    def tensor(self, idx: int) -> object:
        return self.g.Tensors(idx)

    def shape(self, idx: int) -> list[int]:
        t = self.tensor(idx)
        return [int(x) for x in t.ShapeAsNumpy()] if t.ShapeLength() else []  # type: ignore[attr-defined]

    def raw_const(self, idx: int) -> npt.NDArray[np.generic] | None:
        """The constant value of a tensor with a buffer (decoded when sparse), else None."""
        if idx in self.consts:
            return self.consts[idx]
        t = self.tensor(idx)
        buf = self.model.Buffers(t.Buffer())  # type: ignore[attr-defined]
        if buf is None or buf.DataLength() == 0:
            return None
        dtype = self.np_types.get(t.Type())  # type: ignore[attr-defined]
        if dtype is None:
            raise ConversionError(f"tensor {t.Name()!r}: unsupported type {t.Type()}")  # type: ignore[attr-defined]
        arr = np.frombuffer(buf.DataAsNumpy().tobytes(), dtype=dtype)
        if t.Sparsity() is not None:  # type: ignore[attr-defined]
            arr = _densify_tensor(t, arr)
        else:
            arr = arr.reshape(self.shape(idx))
        self.consts[idx] = arr
        return arr

    def const(self, idx: int, what: str) -> npt.NDArray[np.generic]:
        arr = self.raw_const(idx)
        if arr is None:
            raise ConversionError(f"{what}: tensor {idx} must be constant")
        return arr

    def value(self, idx: int, nchw: bool) -> str:
        """ONNX name of a tensor's value in the wanted layout (only 4-D values have two layouts)."""
        if idx not in self.values:
            arr = self.raw_const(idx)
            if arr is None:
                raise ConversionError(f"tensor {idx} is used before it is produced")
            arr = arr.astype(np.float32) if arr.dtype.kind == "f" else arr
            if arr.ndim == 4 and nchw:
                return self.init(arr.transpose(NCHW_FROM_NHWC), "c")
            return self.init(arr, "c")
        name, is_nchw = self.values[idx]
        if len(self.shape(idx)) != 4 or is_nchw == nchw:
            return name
        key = f"{name}->{'nchw' if nchw else 'nhwc'}"
        if key not in self._transposed:
            perm = NCHW_FROM_NHWC if nchw else NHWC_FROM_NCHW
            self._transposed[key] = self.node("Transpose", [name], "tr", perm=list(perm))
        return self._transposed[key]

    def activation(self, name: str, fused: int) -> str:
        from tflite.ActivationFunctionType import ActivationFunctionType as A

        if fused == A.NONE:
            return name
        if fused == A.RELU:
            return self.node("Relu", [name], "relu")
        if fused == A.RELU6:
            return self.node("Clip", [name, self.scalar(0.0), self.scalar(6.0)], "relu6")
        if fused == A.RELU_N1_TO_1:
            return self.node("Clip", [name, self.scalar(-1.0), self.scalar(1.0)], "relu1")
        if fused == A.TANH:
            return self.node("Tanh", [name], "tanh")
        raise ConversionError(f"unsupported fused activation {fused}")

    def pads_same(
        self,
        in_hw: Sequence[int],
        out_hw: Sequence[int],
        k_hw: Sequence[int],
        s_hw: Sequence[int],
        d_hw: Sequence[int],
    ) -> list[int]:
        """ONNX pads [top, left, bottom, right] of TFLite SAME padding (extra row/column at the end)."""
        before, after = [], []
        for i, o, k, s, d in zip(in_hw, out_hw, k_hw, s_hw, d_hw, strict=True):
            total = max((o - 1) * s + (k - 1) * d + 1 - i, 0)
            before.append(total // 2)
            after.append(total - total // 2)
        return before + after

    # -- ops -------------------------------------------------------------------------------------

    def options(self, op: object, cls_name: str) -> object:
        import importlib

        mod = importlib.import_module(f"tflite.{cls_name}")
        opts = getattr(mod, cls_name)()
        table = op.BuiltinOptions()  # type: ignore[attr-defined]
        opts.Init(table.Bytes, table.Pos)
        return opts

    def convert_op(self, op: object) -> None:
        from tflite.Padding import Padding

        code = self.model.OperatorCodes(op.OpcodeIndex())  # type: ignore[attr-defined]
        name = self.op_names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")
        ins = [int(op.Inputs(j)) for j in range(op.InputsLength())]  # type: ignore[attr-defined]
        outs = [int(op.Outputs(j)) for j in range(op.OutputsLength())]  # type: ignore[attr-defined]
        out = outs[0]
        out_shape = self.shape(out)

        if name in ("DEQUANTIZE", "DENSIFY") and self.raw_const(ins[0]) is not None:
            arr = self.const(ins[0], name)
            if name == "DEQUANTIZE":
                q = self.tensor(ins[0]).Quantization()  # type: ignore[attr-defined]
                if arr.dtype.kind in "iu" and q is not None and q.ScaleLength():
                    scale = q.ScaleAsNumpy().astype(np.float32)
                    zero = q.ZeroPointAsNumpy().astype(np.float32) if q.ZeroPointLength() else np.float32(0)
                    axis = q.QuantizedDimension()
                    if scale.size > 1:
                        bshape = [1] * arr.ndim
                        bshape[axis] = scale.size
                        scale, zero = scale.reshape(bshape), np.reshape(zero, bshape)
                    arr = (arr.astype(np.float32) - zero) * scale
                else:
                    arr = arr.astype(np.float32)
            self.consts[out] = arr
            return

        if name in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            cls = "Conv2DOptions" if name == "CONV_2D" else "DepthwiseConv2DOptions"
            o = self.options(op, cls)
            w = self.const(ins[1], name).astype(np.float32)  # CONV: [O,H,W,I]; DW: [1,H,W,C*M]
            in_shape = self.shape(ins[0])
            k_hw = [w.shape[1], w.shape[2]]
            s_hw = [o.StrideH(), o.StrideW()]  # type: ignore[attr-defined]
            d_hw = [o.DilationHFactor(), o.DilationWFactor()]  # type: ignore[attr-defined]
            if o.Padding() == Padding.SAME:  # type: ignore[attr-defined]
                pads = self.pads_same(in_shape[1:3], out_shape[1:3], k_hw, s_hw, d_hw)
            else:
                pads = [0, 0, 0, 0]
            if name == "CONV_2D":
                w_onnx, group = w.transpose(0, 3, 1, 2), 1
            else:
                w_onnx, group = w.transpose(3, 0, 1, 2), in_shape[3]
            inputs = [self.value(ins[0], True), self.init(w_onnx, "w")]
            if len(ins) > 2 and ins[2] >= 0:
                inputs.append(self.init(self.const(ins[2], "bias").astype(np.float32).reshape(-1), "b"))
            y = self.node(
                "Conv",
                inputs,
                "conv",
                kernel_shape=k_hw,
                strides=s_hw,
                dilations=d_hw,
                pads=pads,
                group=group,
            )
            self.values[out] = (self.activation(y, o.FusedActivationFunction()), True)  # type: ignore[attr-defined]
        elif name == "ADD":
            o = self.options(op, "AddOptions")
            four = len(out_shape) == 4
            a, b = (self.value(i, four) for i in ins[:2])
            y = self.node("Add", [a, b], "add")
            self.values[out] = (self.activation(y, o.FusedActivationFunction()), four)  # type: ignore[attr-defined]
        elif name == "PAD":
            p = self.const(ins[1], "PAD paddings").astype(np.int64).reshape(-1, 2)  # NHWC [[b, a], ...]
            four = p.shape[0] == 4
            if four:
                p = p[list(NCHW_FROM_NHWC)]
            pads = self.init(np.concatenate([p[:, 0], p[:, 1]]).astype(np.int64), "pads")
            self.values[out] = (
                self.node("Pad", [self.value(ins[0], four), pads], "pad", mode="constant"),
                four,
            )
        elif name == "MAX_POOL_2D":
            o = self.options(op, "Pool2DOptions")
            in_shape = self.shape(ins[0])
            k_hw = [o.FilterHeight(), o.FilterWidth()]  # type: ignore[attr-defined]
            s_hw = [o.StrideH(), o.StrideW()]  # type: ignore[attr-defined]
            if o.Padding() == Padding.SAME:  # type: ignore[attr-defined]
                pads = self.pads_same(in_shape[1:3], out_shape[1:3], k_hw, s_hw, [1, 1])
            else:
                pads = [0, 0, 0, 0]
            y = self.node(
                "MaxPool", [self.value(ins[0], True)], "pool", kernel_shape=k_hw, strides=s_hw, pads=pads
            )
            self.values[out] = (self.activation(y, o.FusedActivationFunction()), True)  # type: ignore[attr-defined]
        elif name == "RESIZE_BILINEAR":
            o = self.options(op, "ResizeBilinearOptions")
            if o.AlignCorners():  # type: ignore[attr-defined]
                mode = "align_corners"
            elif o.HalfPixelCenters():  # type: ignore[attr-defined]
                mode = "half_pixel"
            else:
                mode = "asymmetric"
            n, h, w_, c = out_shape
            sizes = self.init(np.array([n, c, h, w_], dtype=np.int64), "sizes")
            y = self.node(
                "Resize",
                [self.value(ins[0], True), "", "", sizes],
                "resize",
                mode="linear",
                coordinate_transformation_mode=mode,
            )
            self.values[out] = (y, True)
        elif name == "RESHAPE":
            shape = self.init(np.array(out_shape, dtype=np.int64), "shape")
            self.values[out] = (self.node("Reshape", [self.value(ins[0], False), shape], "reshape"), False)
        elif name == "LOGISTIC":
            src, nchw = self.values[ins[0]] if ins[0] in self.values else (self.value(ins[0], False), False)
            self.values[out] = (self.node("Sigmoid", [src], "sigmoid"), nchw)
        elif name == "HARD_SWISH":
            src, nchw = self.values[ins[0]] if ins[0] in self.values else (self.value(ins[0], False), False)
            self.values[out] = (self.node("HardSwish", [src], "hswish"), nchw)
        elif name == "CONCATENATION":
            o = self.options(op, "ConcatenationOptions")
            axis = int(o.Axis())  # type: ignore[attr-defined]
            rank = len(out_shape)
            axis = axis + rank if axis < 0 else axis
            four = rank == 4
            if four:
                axis = NHWC_FROM_NCHW.index(axis)
            y = self.node("Concat", [self.value(i, four) for i in ins], "concat", axis=axis)
            self.values[out] = (self.activation(y, o.FusedActivationFunction()), four)  # type: ignore[attr-defined]
        elif name == "DEPTH_TO_SPACE":
            o = self.options(op, "DepthToSpaceOptions")
            y = self.node(
                "DepthToSpace", [self.value(ins[0], True)], "d2s", blocksize=int(o.BlockSize()), mode="DCR"
            )  # type: ignore[attr-defined]
            self.values[out] = (y, True)
        else:
            raise ConversionError(f"unsupported TFLite op {name} (operator code {code.BuiltinCode()})")

    # -- the graph -------------------------------------------------------------------------------

    def run(self) -> bytes:
        import onnx
        from onnx import TensorProto, helper

        g = self.g
        if g.InputsLength() != 1:
            raise ConversionError(f"expected one input, found {g.InputsLength()}")
        in_idx = int(g.Inputs(0))
        in_shape = self.shape(in_idx)
        if self.tensor(in_idx).Type() != 0:  # type: ignore[attr-defined]
            raise ConversionError("the input must be float32")
        self.values[in_idx] = (INPUT_NAME, False)
        for i in range(g.OperatorsLength()):
            self.convert_op(g.Operators(i))

        n_out = g.OutputsLength()
        names = self.output_names or [f"output_{j}" for j in range(n_out)]
        if len(names) != n_out:
            raise ConversionError(f"{len(names)} output names given, the model has {n_out} outputs")
        outputs = []
        for j in range(n_out):
            idx = int(g.Outputs(j))
            src = self.value(idx, False)
            self.nodes.append(helper.make_node("Identity", [src], [names[j]], name=names[j]))
            outputs.append(helper.make_tensor_value_info(names[j], TensorProto.FLOAT, self.shape(idx)))
        graph = helper.make_graph(
            self.nodes,  # type: ignore[arg-type]
            "blazepose",
            [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, in_shape)],
            outputs,
            initializer=self.inits,  # type: ignore[arg-type]
        )
        model = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name="doasido-tflite2onnx",
            producer_version="1",
        )
        model.ir_version = IR_VERSION
        onnx.checker.check_model(model, full_check=True)
        return bytes(model.SerializeToString(deterministic=True))


def default_output_names(n_outputs: int) -> tuple[str, ...] | None:
    """The stable output names for a BlazePose model with this many outputs (None: generic names)."""
    if n_outputs == len(DETECTOR_OUTPUTS):
        return DETECTOR_OUTPUTS
    if n_outputs == len(LANDMARK_OUTPUTS):
        return LANDMARK_OUTPUTS
    return None


def convert_bytes(data: bytes, output_names: Sequence[str] | None = None) -> bytes:
    """Convert a TFLite flatbuffer to serialised ONNX bytes.

    Args:
        data: the ``.tflite`` file's bytes.
        output_names: ONNX output names in TFLite output order; None picks the BlazePose names
            (:data:`DETECTOR_OUTPUTS` or :data:`LANDMARK_OUTPUTS`) from the output count.

    Raises:
        ConversionError: an unsupported op or tensor; the message names it.
    """
    conv = _Converter(data, output_names)
    if output_names is None:
        conv.output_names = list(default_output_names(conv.g.OutputsLength()) or ()) or None
    return conv.run()


def convert_file(src: Path, dest: Path, output_names: Sequence[str] | None = None) -> float:
    """Convert ``src`` (.tflite) into ``dest`` (.onnx), written atomically; return the seconds taken."""
    t0 = time.perf_counter()
    out = convert_bytes(src.read_bytes(), output_names)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".part-{dest.name}")
    tmp.write_bytes(out)
    tmp.replace(dest)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="input .tflite")
    ap.add_argument("dest", type=Path, help="output .onnx")
    ap.add_argument("--outputs", default=None, help="comma-separated output names (default: BlazePose names)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="tflite2onnx: %(message)s")
    try:
        secs = convert_file(args.src, args.dest, args.outputs.split(",") if args.outputs else None)
    except (ConversionError, OSError) as err:
        log.error("error: %s: %s", args.src, err)
        return 1
    log.info("%s -> %s in %.2f s", args.src, args.dest, secs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
