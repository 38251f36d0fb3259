"""The transfer's stages called directly on a TransferState (issue #14): ground, contacts, retarget."""

from pathlib import Path

import pytest

from tests.helpers.scenes import source_and_target_bodies

bpy = pytest.importorskip("bpy")


def _state(mode, src, tgt, reuse=False):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.doasido_addon.transfer.state import TransferState

    settings = tf.TransferSettings(contacts=mode)
    state = TransferState(source=Path("/nowhere/s.mp4"), targets=[], settings=settings, outputs=None,
                          reuse_scene=reuse)  # fmt: skip
    state.source_arm, state.target_arm = src, tgt
    return state


def _run(stage, state):
    from doasido.doasido_addon.transfer import job as tf

    st = tf.StageStatus(stage.__name__)
    list(stage(state, bpy.context, st))
    return st


def test_contacts_then_retarget_stages_leave_their_results_on_the_state(doasido):
    from doasido.doasido_addon.scene import retarget as rt
    from doasido.doasido_addon.transfer import stages

    src, tgt = source_and_target_bodies()
    state = _state("auto", src, tgt)
    state.source_motion = stages.read_source_motion(src)
    assert state.source_motion.pose.shape == (36, 24, 3) and state.source_motion.first_frame == 1
    z0 = src.matrix_world.translation.z
    stages.ground(state, bpy.context)  # the demo motion stands on the armature's ground, z = 0
    assert len(state.levels) == 1 and abs(state.levels[0].height) < 1e-4 and abs(state.ground_shift_m) < 2e-2
    assert src.matrix_world.translation.z - z0 == pytest.approx(state.ground_shift_m, abs=1e-6)  # moved once
    st = _run(stages.contacts, state)
    made = rt.contacts_of(bpy.context.scene, tgt)
    assert st.numbers["contacts"] == len(made) > 0 and st.numbers["mode"] == "auto"
    assert st.numbers["kinds"] == {"FLOOR": len(made)}  # the demo motion stands on its feet
    assert st.summary == f"{len(made)} contacts ({len(made)} floor)"
    # The artist's contacts are kept as they are with "scene" (and with "auto" when the scene is reused).
    again = _run(stages.contacts, _state("auto", src, tgt, reuse=True))
    assert again.state == "cached" and again.numbers["contacts"] == len(made)

    st = _run(stages.retarget, state)
    assert st.numbers["frames"] == 36 and st.numbers["windows"] >= 1 and st.numbers["contacts_missed"] == 0
    assert state.run is not None and state.run.result.pose.shape == (36, 24, 3)
    assert state.run_first_frame == 1 and len(state.run.contacts) == len(made)
    assert state.warnings == [] and "NOT MET" not in st.summary

    none = _run(stages.contacts, _state("none", src, tgt))
    assert none.numbers["contacts"] == 0 and rt.contacts_of(bpy.context.scene, tgt) == []
    assert none.summary == "0 contacts (none)"
