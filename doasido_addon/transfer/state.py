"""What the transfer's stages hand each other: one typed state object (issue #14).

Each stage (:mod:`.transfer_stages`, :mod:`.transfer_render`) is a generator ``stage(state, context, st)``
that reads what it needs from the :class:`TransferState` and writes its results to it; the driver
(:class:`.transfer.TransferJob`) runs them in order. The scene is read back only where an artist may
have edited it: the footage set-up, the Source and Target bodies and the contact empties.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


class CancelledError(Exception):
    """Raised inside the job when the user cancelled (not an error)."""


@dataclass(frozen=True)
class SourceMotion:
    """The Source body's keyed motion, read once from its Action after the estimate stage.

    Attributes:
        pose: (F, 24, 3) float64 axis-angle, radians, body space (what the Action holds: float32 keys).
        trans: (F, 3) float64 root translation, metres, body space.
        first_frame: the scene frame of motion frame 0.
    """

    pose: np.ndarray
    trans: np.ndarray
    first_frame: int


@dataclass
class TransferState:
    """The transfer's inputs, and the results each stage leaves for the next.

    Attributes:
        source: the source video.
        targets: the target videos (empty: the scene's Target body).
        settings: the ``transfer.TransferSettings``.
        outputs: the ``transfer.TransferOutputs``.
        reuse_scene: keep what the scene already has when it matches (the UI).
        cancelled: set to stop between steps (and inside the worker threads' loops).
        cache_dir: ``transfer_cache_dir()``, fixed when the run starts.
        stage_index: the running stage's index in ``STAGES`` (the driver sets it).
        n_stages: ``len(STAGES)``.
        progress: the run's progress, 0..1.
        warnings: the run's warnings, in order.
        footage: import: the source's ``solvers.io.video.FootageInfo``.
        track: estimate: the source person's ``PoseTrack``.
        source_arm: estimate: the Source body's armature.
        source_motion: estimate: the Source's motion (:class:`SourceMotion`).
        levels: estimate: the support levels the source stands on (``SupportLevel``), lowest (z = 0) first.
        ground_shift_m: estimate: the vertical shift that put the lowest level at z = 0, metres.
        target_arm: target: the Target body's armature.
        target_appearance: target: how the target person looks in the target footage
            (``solvers.quality.appearance.AppearanceStats``), None for the scene's own Target.
        run: retarget: the ``retarget.RetargetRun``.
        run_first_frame: retarget: the scene frame of the retargeted motion's frame 0.
        plate: plate: the ``PlateSequence``.
        lighting: render: the plate's ``LightingEstimate``.
        source_appearance: render: how the source actor looks in the source footage (``AppearanceStats``).
        grade: render: the character's grade (``solvers.plate.grade.CharacterGrade``).
        hidden_for_render: render: the other bodies' objects hidden while rendering.
        frame_pngs: render: the output frames in order (the Poisson-blended ones with ``blend="poisson"``).
        fg_pngs: render: the graded character's layer (straight RGBA PNG) of each output frame.
        render_numbers: render: the render's numbers (also the report's "render").
        output_poses: quality: the output frames' pose pass (``solvers.quality.limbs.OutputPoses``).
        cluster_session: render: the Ray cluster's ``solvers.pipeline.cluster.ClusterSession`` while the
            render stage runs (``--ray``), else None.
    """

    source: Path
    targets: list[Path]
    settings: Any
    outputs: Any
    reuse_scene: bool = False
    cancelled: threading.Event = field(default_factory=threading.Event)
    cache_dir: Path | None = None
    stage_index: int = 0
    n_stages: int = 1
    progress: float = 0.0
    warnings: list[str] = field(default_factory=list)
    footage: Any = None
    track: Any = None
    source_arm: Any = None
    source_motion: SourceMotion | None = None
    levels: tuple = ()
    ground_shift_m: float = 0.0
    target_arm: Any = None
    target_appearance: Any = None
    run: Any = None
    run_first_frame: int = 0
    plate: Any = None
    lighting: Any = None
    source_appearance: Any = None
    grade: Any = None
    hidden_for_render: list = field(default_factory=list)
    frame_pngs: list[Path] = field(default_factory=list)
    fg_pngs: list[Path] = field(default_factory=list)
    render_numbers: dict = field(default_factory=dict)
    output_poses: Any = None
    cluster_session: Any = None

    def check_cancel(self):
        """Raise :class:`CancelledError` when the run was cancelled."""
        if self.cancelled.is_set():
            raise CancelledError()

    def share(self, frac):
        """The run's progress when the running stage is ``frac`` (0..1) done."""
        return (self.stage_index + min(max(float(frac), 0.0), 1.0)) / self.n_stages

    def wait(self, fn: Callable[[], Any], share: Callable[[], float] | None = None) -> Generator:
        """Run ``fn()`` (no bpy) in a worker thread, yielding while it runs; returns its result.

        Args:
            fn: the work.
            share: the run's progress meanwhile (polled), or None to keep it.

        Raises:
            CancelledError: the run was cancelled meanwhile; ``fn``'s own exception as it was.
        """
        box: dict = {}

        def work():
            try:
                box["value"] = fn()
            except BaseException as err:  # handed to the main thread
                box["error"] = err

        th = threading.Thread(target=work, name="doasido-transfer", daemon=True)
        th.start()
        while th.is_alive():
            th.join(0.05)
            if share is not None:
                self.progress = share()
            yield self.progress
        if "error" in box:
            raise box["error"]
        self.check_cancel()
        return box.get("value")


def drain(job, cancelled):
    """Run a bpy-free job's ``steps()`` to the end (or a cancel); returns its ``result``.

    Raises:
        SceneError: the job stopped without a result although nobody cancelled it.
    """
    from ...solvers.errors import SceneError

    for _ in job.steps():
        if cancelled.is_set():
            return None
    if job.result is None and not cancelled.is_set():
        raise SceneError(f"{type(job).__name__} stopped without a result")
    return job.result


__all__ = ["CancelledError", "SourceMotion", "TransferState", "drain"]
