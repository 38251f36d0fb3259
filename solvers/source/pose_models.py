"""Locate the converted BlazePose ONNX models and open onnxruntime sessions on them.

No bpy, and no onnxruntime import at module level (it is imported inside :func:`load_session`). The
models are made at build time by ``make models`` (scripts/fetch_models.py) and bundled in the extension
zip under ``data/models/``; nothing is ever downloaded at run time.

Model names and tensors (all float32; the input is named ``input_1`` and is NHWC RGB):

- ``pose_detection``: input (1, 224, 224, 3) in [-1, 1] (``x / 127.5 - 1``), letterboxed;
  outputs ``boxes`` (1, 2254, 12), 224-pixel units relative to the SSD anchors, and ``scores``
  (1, 2254, 1) logits.
- ``pose_landmark_lite`` / ``pose_landmark_full`` / ``pose_landmark_heavy``: input (1, 256, 256, 3) in
  [0, 1], the rotated ROI crop; outputs ``landmarks`` (1, 195) = 39 x (x, y, z, visibility, presence)
  in ROI pixels, ``flag`` (1, 1) presence in [0, 1], ``mask`` (1, 256, 256, 1) segmentation logits,
  ``heatmap`` (1, 64, 64, 39) logits, ``world`` (1, 117) = 39 x 3 metres, hip-centred, ROI frame.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

from ..body.assets import cache_dir, package_data_dir
from ..errors import ModelFileError

#: Every model name ``make models`` can produce; lite and heavy need npm at build time.
MODEL_NAMES = ("pose_detection", "pose_landmark_lite", "pose_landmark_full", "pose_landmark_heavy")
#: The models that come from the npm package (skipped by ``make models`` without npm).
NPM_MODELS = ("pose_landmark_lite", "pose_landmark_heavy")
#: Environment variable naming an extra folder searched first.
ENV_VAR = "DOASIDO_MODELS"
#: Output names of each model, in order.
DETECTOR_OUTPUTS = ("boxes", "scores")
LANDMARK_OUTPUTS = ("landmarks", "flag", "mask", "heatmap", "world")
INPUT_NAME = "input_1"


def search_dirs() -> list[Path]:
    """Folders searched for ``<name>.onnx``, in order.

    ``$DOASIDO_MODELS`` (when set), ``<package>/data/models/``, then ``<user cache>/models``.
    """
    dirs = []
    env = os.environ.get(ENV_VAR)
    if env:
        dirs.append(Path(env))
    dirs.append(package_data_dir() / "models")
    dirs.append(cache_dir() / "models")
    return dirs


def model_path(name: str) -> Path:
    """Path of the ONNX file of a pose model.

    Args:
        name: one of :data:`MODEL_NAMES`.

    Returns:
        The first existing ``<dir>/<name>.onnx`` of :func:`search_dirs`.

    Raises:
        ModelFileError: unknown name, or the file is in none of the folders; says how to fix it.
    """
    if name not in MODEL_NAMES:
        raise ModelFileError(f"unknown pose model '{name}'; available: {', '.join(MODEL_NAMES)}")
    dirs = search_dirs()
    for d in dirs:
        path = d / f"{name}.onnx"
        if path.is_file():
            return path
    hint = " (lite and heavy need npm when running 'make models')" if name in NPM_MODELS else ""
    raise ModelFileError(
        f"pose model {name}.onnx not found in {', '.join(str(d) for d in dirs)}: run 'make models' in the "
        f"doasido checkout{hint}, or reinstall the extension zip"
    )


#: Intra-op threads of a pose session by default: one, so that decoding, resizing and the mask work of
#: the video pass (their own threads) keep the second core of a 2-core machine (BENCHMARKS.md, issue #17).
DEFAULT_THREADS = 1


def session_options(threads: int = DEFAULT_THREADS) -> Any:
    """The ``onnxruntime.SessionOptions`` of every pose session.

    All graph optimisations (constant folding, Conv+activation fusion, NCHWc layout), sequential
    execution, ``threads`` intra-op threads and one inter-op thread, and no spin-waiting: an idle worker
    thread sleeps instead of busy-polling between the many small kernels; on 2 cores shared with decoding
    and other processes the polling about doubled the video pass's time (BENCHMARKS.md, issue #17). The
    outputs do not depend on these settings (the same numbers for 1 and 2 threads, polling or not).

    Args:
        threads: intra-op threads (>= 1).

    Raises:
        ModelFileError: ``threads`` < 1, or onnxruntime is not installed.
    """
    if threads < 1:
        raise ModelFileError(f"threads must be >= 1, got {threads}")
    ort = _onnxruntime()
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return opts


def _onnxruntime() -> Any:
    try:
        return importlib.import_module("onnxruntime")
    except ImportError as err:
        raise ModelFileError(
            "onnxruntime is not installed: reinstall the doasido extension zip (it bundles it), "
            "or run 'make venv'"
        ) from err


def load_session(name: str, threads: int = DEFAULT_THREADS) -> Any:
    """Open an onnxruntime ``InferenceSession`` on a pose model, on the CPU (:func:`session_options`).

    Args:
        name: one of :data:`MODEL_NAMES`.
        threads: intra-op threads (>= 1).

    Returns:
        An ``onnxruntime.InferenceSession`` with the CPU execution provider; feed ``{"input_1": x}``
        with the shapes of the module docstring.

    Raises:
        ModelFileError: the model is missing or unreadable, or onnxruntime is not installed.
    """
    if threads < 1:
        raise ModelFileError(f"threads must be >= 1, got {threads}")
    path = model_path(name)
    opts = session_options(threads)
    ort = _onnxruntime()
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own (non-exported) exception types
        raise ModelFileError(
            f"cannot load pose model {path}: {err}; delete it and run 'make models' again"
        ) from err
