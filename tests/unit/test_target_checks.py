"""Build Target's bad-input checks (solvers.target.checks) on synthetic people (issue #5 §5)."""

import numpy as np
import pytest

from solvers.errors import SolverInputError, TrackingError
from solvers.target import checks as tc

SIZE = (360, 480)  # image (W, H) pixels
SCALE = 0.5  # mask pixels per image pixel
FPS = 30.0
#: Landmark heights as fractions of the keypoint height (0 = nose, 1 = toes), and half-widths of the
#: left landmarks (BlazePose: odd indices are the left side).
_Y = {0: 0.0, 11: 0.17, 13: 0.35, 15: 0.5, 23: 0.52, 25: 0.74, 27: 0.95, 29: 0.97, 31: 1.0}
_HALF = {11: 0.12, 13: 0.15, 15: 0.16, 23: 0.08, 25: 0.07, 27: 0.06, 29: 0.06, 31: 0.06}
RED_BLUE = ((0, 0, 200), (160, 40, 20))  # BGR shirt, trousers
GREEN_GREY = ((40, 180, 40), (120, 120, 120))


def person_keypoints(height_px, cx=180.0, top=40.0):
    """(33, 2) image pixels of an upright person ``height_px`` tall (keypoint extent)."""
    kp = np.zeros((33, 2))
    for i in range(33):
        left = i if i % 2 else i - 1
        y = _Y.get(left, 0.03 if i < 11 else 0.55) if i else 0.0  # face, hands
        half = _HALF.get(left, 0.02 if i < 11 else 0.17) if i else 0.0
        kp[i] = (cx + (half if i % 2 else -half) * height_px, top + y * height_px)
    return kp


def person_frame(kp, colours, rng, brightness=1.0, mask_fill=True):
    """BGR image at mask resolution and the mask of a person with a shirt and trousers."""
    h, w = round(SIZE[1] * SCALE), round(SIZE[0] * SCALE)
    img = rng.integers(90, 140, (h, w, 3)).astype(np.float64)  # grey noisy background
    mask = np.zeros((h, w), np.uint8)
    k = kp * SCALE
    x0, x1 = int(k[[11, 12], 0].min()), int(np.ceil(k[[11, 12], 0].max()))
    y_sh, y_hip, y_ank = (int(np.mean(k[list(p), 1])) for p in (tc.SHOULDERS, tc.HIPS, tc.ANKLES))
    shirt, trousers = (np.asarray(c, np.float64) * brightness for c in colours)
    img[y_sh:y_hip, x0:x1] = shirt + rng.normal(0, 6, (y_hip - y_sh, x1 - x0, 3))
    img[y_hip:y_ank, x0:x1] = trousers + rng.normal(0, 6, (y_ank - y_hip, x1 - x0, 3))
    if mask_fill:
        mask[int(k[0, 1]) : y_ank, x0:x1] = 255
    return np.clip(img, 0, 255).astype(np.uint8), mask


def make_view(n=200, height_px=300.0, people=None, masked=None, fps=FPS, seed=0, drift=0.0):
    """A tracked view (ViewInput) and its per-frame descriptors.

    people: list of (first, last, colours) frame ranges (default: one person throughout).
    masked: (F,) bool, frames whose mask is empty.
    drift: brightness falls linearly by this fraction over the clip (lighting).
    """
    rng = np.random.default_rng(seed)
    people = people or [(0, n - 1, RED_BLUE)]
    kp = np.zeros((n, 33, 2))
    masks, desc = [], np.zeros((n, 2, 128))
    for f in range(n):
        kp[f] = person_keypoints(height_px, cx=180.0 + 20 * np.sin(f / 15.0))
        colours = next(c for a, b, c in people if a <= f <= b)
        img, mask = person_frame(
            kp[f], colours, rng, 1.0 - drift * f / n, not (masked is not None and masked[f])
        )
        masks.append(mask)
        desc[f] = tc.appearance_descriptor(img, mask, kp[f] * SCALE)
    vis = np.full((n, 33), 0.9)
    view = tc.ViewInput("cam01.mp4", kp, vis, np.ones(n, bool), np.stack(masks), SCALE, fps)
    return view, desc


def source(descs):
    """A descriptors callable over per-view (F, 2, 128) arrays that records the frames asked for."""
    asked = []

    def get(i, frames):
        asked.append((i, frames))
        return descs[i][frames]

    get.asked = asked
    return get


def test_descriptor_tells_garments_apart():
    rng = np.random.default_rng(1)
    kp = person_keypoints(300.0)
    a = tc.appearance_descriptor(*person_frame(kp, RED_BLUE, rng), kp * SCALE)
    a2 = tc.appearance_descriptor(*person_frame(kp, RED_BLUE, rng), kp * SCALE)
    b = tc.appearance_descriptor(*person_frame(kp, GREEN_GREY, rng), kp * SCALE)
    assert a.shape == (2, 128) and np.allclose(a.sum(axis=1), 1.0)
    assert tc.descriptor_similarity(a, a2) > 0.9
    assert tc.descriptor_similarity(a, b) < 0.2
    # Legs out of the mask: that band is missing and only the shirt is compared.
    img, mask = person_frame(kp, RED_BLUE, rng)
    mask[int(kp[23, 1] * SCALE) - 1 :] = 0
    c = tc.appearance_descriptor(img, mask, kp * SCALE)
    assert np.isnan(c[1]).all() and not np.isnan(c[0]).any()
    assert tc.descriptor_similarity(a, c) > 0.85
    assert np.isnan(tc.descriptor_similarity(c[[1, 1]], c))
    with pytest.raises(SolverInputError, match="resize to the mask"):
        tc.appearance_descriptor(img[:10], mask, kp * SCALE)


def test_someone_else_in_the_middle_is_dropped_with_a_one_line_warning():
    view, desc = make_view(people=[(0, 79, RED_BLUE), (80, 120, GREEN_GREY), (121, 199, RED_BLUE)])
    get = source([desc])
    check = tc.check_views([view], get)
    v = check.views[0]
    assert v.used and v.identity.n_identities == 2 and v.identity.frames == (159, 41)
    assert v.identity.change_frames == (80, 121)
    assert not v.keep[80:121].any() and v.keep[:80].all() and v.keep[121:].all()
    assert v.other_person_frames == 41
    assert check.warnings == ("cam01.mp4: frames 81–121 (2.67–4.03 s) show a different person; not used",)
    assert len(get.asked[0][1]) == 200  # every frame sampled (under max_samples)


def test_tracker_jumping_to_another_person_after_the_target_leaves():
    view, desc = make_view(people=[(0, 149, RED_BLUE), (150, 199, GREEN_GREY)])
    check = tc.check_views([view], source([desc]))
    assert check.views[0].keep[:150].all() and not check.views[0].keep[150:].any()
    assert "frames 151–200" in check.warnings[0]


def test_long_clips_are_sampled():
    view, desc = make_view(n=200, people=[(0, 149, RED_BLUE), (150, 199, GREEN_GREY)])
    get = source([desc])
    check = tc.check_views([view], get, tc.CheckSettings(max_samples=50))
    assert len(get.asked[0][1]) == 50
    split = check.views[0].identity
    assert abs(split.change_frames[0] - 150) <= 4 and abs(split.frames[1] - 50) <= 4


def test_lighting_drift_and_a_brief_flicker_are_the_same_person():
    view, desc = make_view(drift=0.5)  # half as bright at the end
    assert tc.check_views([view], source([desc])).views[0].identity.n_identities == 1
    view, desc = make_view(people=[(0, 99, RED_BLUE), (100, 102, GREEN_GREY), (103, 199, RED_BLUE)])
    check = tc.check_views([view], source([desc]))
    assert check.views[0].identity.n_identities == 1 and check.views[0].keep.all() and check.warnings == ()


def test_no_dominant_person_is_a_one_line_error():
    view, desc = make_view(people=[(0, 109, RED_BLUE), (110, 199, GREEN_GREY)])
    with pytest.raises(TrackingError, match=r"cam01.mp4: 2 different people .* none dominates") as err:
        tc.check_views([view], source([desc]))
    assert "\n" not in str(err.value) and "trim the video" in str(err.value)
    # Among good views, such a view is left out with a warning and the others are used.
    good, gdesc = make_view(seed=1)
    good = tc.ViewInput("cam02.mp4", good.keypoints, good.visibility, good.valid, good.masks, SCALE, FPS)
    check = tc.check_views([view, good], source([desc, gdesc]))
    assert check.used == (1,) and not check.views[0].used and "none dominates" in check.views[0].reason
    assert any(w.startswith("cam01.mp4: not used: 2 different people") for w in check.warnings)


def test_tiny_person_error_and_warning():
    view, desc = make_view(n=40, height_px=60.0)
    with pytest.raises(TrackingError, match=r"cam01.mp4: the person is only 60 px tall \(need at least 100"):
        tc.check_views([view], source([desc]))
    small, sdesc = make_view(n=40, height_px=150.0)
    check = tc.check_views([small], source([sdesc]))
    assert check.views[0].used and check.views[0].person_height_px == pytest.approx(150.0)
    assert len(check.warnings) == 1 and "only 150 px tall (75 px in the masks)" in check.warnings[0]
    assert "texture will be soft" in check.warnings[0]
    big, bdesc = make_view(n=40, height_px=300.0)
    assert tc.check_views([big], source([bdesc])).warnings == ()
    # A tiny view among good ones is left out, with a warning; its frames are never read.
    tiny = tc.ViewInput("cam02.mp4", view.keypoints, view.visibility, view.valid, view.masks, SCALE, FPS)
    get = source([bdesc, desc])
    check = tc.check_views([big, tiny], get)
    assert check.used == (0,) and not check.views[1].keep.any()
    assert check.warnings == (
        "cam02.mp4: not used: the person is only 60 px tall (need at least 100 px, 200+ for a sharp "
        "texture): film closer or at a higher resolution",
    )
    assert [i for i, _ in get.asked] == [0]


def test_masked_out_person_error_and_warning():
    view, desc = make_view(n=40, masked=np.ones(40, bool))
    with pytest.raises(TrackingError, match=r"cam01\.mp4: the person's mask is empty in every tracked frame"):
        tc.check_views([view], source([desc]))
    masked = np.arange(40) % 10 < 7  # 70 % of the frames masked out
    view, desc = make_view(n=40, masked=masked)
    get = source([desc])
    check = tc.check_views([view], get)
    v = check.views[0]
    assert v.used and v.mask_frames == 12 and (v.masked_out == masked).all() and (v.keep == ~masked).all()
    assert check.warnings == (
        "cam01.mp4: the person's mask is empty in 70% of the tracked frames (masked out or hidden): the "
        "silhouettes and texture come from the other 12 frames",
    )
    assert not np.isin(get.asked[0][1], np.flatnonzero(masked)).any()  # masked-out frames are not judged
    # A near-empty mask (a few pixels) counts as masked out.
    m = view.masks.copy()
    m[:] = 0
    m[:, 100:103, 90:93] = 255
    assert (tc.mask_coverage(m, SCALE, view.keypoints, view.visibility) < 0.05).all()


def test_no_person_views():
    empty = tc.ViewInput("cam02.mp4", np.zeros((0, 33, 2)), np.zeros((0, 33)), np.zeros(0, bool),
                         np.zeros((0, 8, 8), np.uint8), 1.0, FPS)  # fmt: skip
    with pytest.raises(TrackingError, match=r"cam02\.mp4: no person found"):
        tc.check_views([empty])
    view, desc = make_view(n=30)
    check = tc.check_views([view, empty], source([desc, None]))
    assert check.used == (0,) and check.warnings[0].startswith("cam02.mp4: not used: no person found")
    tiny, _ = make_view(n=30, height_px=50.0)
    with pytest.raises(TrackingError, match=r"^no usable video: cam01.mp4: the person is only 50 px .*; "
                                            r"cam02.mp4: no person found"):  # fmt: skip
        tc.check_views([tiny, empty])


def test_unseen_texture_warning():
    assert tc.unseen_warning(0.05) is None and tc.unseen_warning(0.25) is None
    msg = tc.unseen_warning(0.52)
    assert msg.startswith("52% of the body was never seen (filled by mirroring and inpainting)")
    assert "from all sides" in msg and "\n" not in msg


def test_helpers():
    assert tc.frame_runs([3, 4, 5, 9, 11, 12]) == [(3, 5), (9, 9), (11, 12)]
    assert tc.describe_runs([(79, 119)], 40.0) == "frames 80–120 (1.98–3.00 s)"
    assert tc.describe_runs([(0, 0)], 10.0) == "frame 1 (0.00–0.10 s)"
    assert tc.describe_runs([(0, 1), (5, 6), (9, 9), (20, 21)], 10.0).endswith(", …")
    assert list(tc.sample_frames(np.arange(10) % 2 == 0, 3)) == [0, 4, 8]
    assert tc.person_height_px(np.zeros((2, 33, 2)), np.zeros((2, 33)), np.ones(2, bool)) == 0.0
    with pytest.raises(SolverInputError, match="min_person_px"):
        tc.check_views([make_view(n=5)[0]], settings=tc.CheckSettings(min_person_px=300.0))
