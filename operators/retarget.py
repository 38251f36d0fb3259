"""Retarget: the source motion onto the target body with its contacts (paper §3.4, eq. 6)."""

import bpy

from .. import ids
from ..doasido_addon.scene import retarget
from ..solvers.errors import DoAsIDoError
from ._retarget_common import poll_bodies, source_body, target_body


class DOASIDO_OT_retarget(bpy.types.Operator):
    """Solve the windowed space-time retargeting and key the result on the target (replaces its last one)"""

    bl_idname = ids.OP_RETARGET
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        """Needs a source with motion and another body as target."""
        return poll_bodies(cls, context)

    def execute(self, context):
        """Read, solve, write; report the numbers."""
        from ..solvers.retarget.spacetime import RetargetSettings
        from ..solvers.retarget.spacetime_window import RetargetWeights

        d = context.scene.doasido
        try:
            settings = RetargetSettings(
                window_s=d.window_seconds,
                weights=RetargetWeights(d.alpha_displacement, d.alpha_constraint, d.alpha_regularisation),
            )
            run = retarget.retarget(
                context, source_body(context), target_body(context), settings=settings,
                grounding=d.foot_lock == "grounding",
            )  # fmt: skip
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        res = run.result
        worst = max((r.max_m for r in res.constraint_residuals), default=0.0)
        n = res.pose.shape[0]
        failed = sum(w.status.value == "FAILED" for w in res.windows)
        converged = sum(w.status.value == "CONVERGED" for w in res.windows)
        msg = (
            f"Retargeted {n} frames in {len(res.windows)} windows ({converged} converged) "
            f"({n / max(run.seconds, 1e-9):.0f} frames/s), "
            f"{len(run.contacts)} contacts, worst {1000 * worst:.1f} mm"
            + (f", {failed} windows FAILED" if failed else "")
        )
        missed = retarget.missed_contacts(run)
        if missed:
            msg += f", {len(missed)} contact{'s' if len(missed) > 1 else ''} NOT MET"
        d.retarget_status = msg
        self.report({"WARNING"} if failed or missed else {"INFO"}, msg)
        for line in missed:
            self.report({"WARNING"}, line)
        return {"FINISHED"}


CLASSES = (DOASIDO_OT_retarget,)
