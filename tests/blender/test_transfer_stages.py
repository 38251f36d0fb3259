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


def test_output_appearance_measures_the_character_where_its_layer_is_opaque(doasido, tmp_path):
    """Regression for #15: the report's appearance is the output's torso and legs against the references."""
    from types import SimpleNamespace

    import cv2
    import numpy as np
    from doasido.doasido_addon.transfer import stages
    from doasido.solvers.quality.appearance import AppearanceStats, RegionAppearance, bgr_to_lab

    h, w = 120, 80
    kp = np.zeros((33, 2))
    vis = np.zeros(33)
    for i, (x, y) in {11: (50, 20), 12: (30, 20), 23: (48, 60), 24: (32, 60), 25: (48, 85), 26: (32, 85),
                      27: (48, 110), 28: (32, 110)}.items():  # fmt: skip
        kp[i], vis[i] = (x, y), 1.0
    shirt, trousers = (40, 60, 160), (90, 70, 50)  # BGR
    frames, fgs = [], []
    for f in range(3):
        img = np.full((h, w, 3), 255, np.uint8)  # a white plate: must stay out of the character's pixels
        img[18:62, 28:53] = shirt
        img[62:114, 28:53] = trousers
        fg = np.zeros((h, w, 4), np.uint8)
        fg[18:114, 28:53, 3] = 255
        frames.append(tmp_path / f"frame_{f}.png")
        fgs.append(tmp_path / f"fg_{f}.png")
        cv2.imwrite(str(frames[-1]), img)
        cv2.imwrite(str(fgs[-1]), fg)
    poses = SimpleNamespace(found=np.ones(3, bool), keypoints=np.repeat(kp[None], 3, 0),
                            visibility=np.repeat(vis[None], 3, 0))  # fmt: skip
    shirt_lab = [float(v) for v in bgr_to_lab(np.array(shirt, np.uint8))]
    trousers_lab = [float(v) for v in bgr_to_lab(np.array(trousers, np.uint8))]

    def stats(torso_l, legs_lab):
        region = lambda lab: RegionAppearance(tuple(lab), 100, 100, 1)  # noqa: E731
        return AppearanceStats(region((torso_l, shirt_lab[1] + 3.0, shirt_lab[2] - 4.0)), region(legs_lab),
                               0.001, 1000, 1, 1)  # fmt: skip

    source, target = stats(shirt_lab[0] / 1.25, trousers_lab), stats(50.0, trousers_lab)
    state = SimpleNamespace(frame_pngs=frames, fg_pngs=fgs, source_appearance=source,
                            target_appearance=target)  # fmt: skip
    look = stages.output_appearance(state, poses)
    assert look["luminance_ratio_vs_source_actor"] == {"torso": 1.25, "legs": 1.0}
    assert look["chroma_delta_vs_target"] == {"torso": 5.0, "legs": 0.0}
    assert look["blown_share"] == 0.0 and look["blown_share_target"] == 0.001
    assert look["goals_met"] == {"luminance": False, "chroma": True, "blown": True, "all": False}
    np.testing.assert_allclose(look["output"]["torso"]["median_lab"], shirt_lab, atol=1e-3)
    state.target_appearance = None  # the scene's own Target: no colour reference
    look = stages.output_appearance(state, poses)
    assert look["chroma_delta_vs_target"] == {"torso": None, "legs": None} and look["target"] is None
