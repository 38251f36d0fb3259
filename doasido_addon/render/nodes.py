"""doasido's compositor tree: the render over the plate sequence, graded to match it (issue #6 §2).

:func:`build_compositor` builds the tree; :func:`sync_region_mask` keeps its "Rendered region" mask on
the render border (:mod:`.composite_border`); :func:`final_socket` is the composite the outputs read.

Verified on bpy 5.0.1:

* With ``film_transparent`` and the view layer's ``cycles.use_pass_shadow_catcher`` **off**, the
  catcher's shadow is in the Combined pass as black with partial alpha (monochrome, "approximate").
  With the pass **on**, Render Layers gets a "Shadow Catcher" output, a multiplicative ratio (1 =
  unshadowed, 0.37 in a sun shadow, > 1 where light bounces off the body onto the floor), and the
  shadow leaves the Combined alpha. ``shadow="pass"`` (default) multiplies the plate by that pass
  clamped to ≤ 1; ``shadow="alpha"`` uses the Combined alpha.
* Compositor: ``CompositorNodeImage`` (``frame_start``/``frame_duration``/``frame_offset``/``use_cyclic``),
  ``CompositorNodeRLayers``, ``ShaderNodeMix`` (``blend_type`` MULTIPLY/DARKEN; there is no
  ``CompositorNodeMixRGB``), ``CompositorNodePremulKey`` (Type 'To Straight'), ``CompositorNodeColorBalance``
  (Type 'Offset/Power/Slope (ASC-CDL)'; inputs "Base Offset", "Color Offset", ... by identifier),
  ``CompositorNodeExposure``, ``CompositorNodeAlphaOver`` (Background, Foreground, Fac, Type, Straight Alpha),
  ``CompositorNodeScale`` (Type 'Render Size', Frame Type 'Stretch'), a ``NodeGroupOutput`` "Image" socket.
* Render border (``render.use_border``, ``use_crop_to_border = False``): Render Layers' Image is full
  size and transparent outside the border, but the Shadow Catcher pass is (0, 0, 0, 1) there, so the
  plate multiply is masked by a ``CompositorNodeBoxMask`` whose "Size" is relative to the image
  *width* on both axes.
"""

from __future__ import annotations

import re
from pathlib import Path

import bpy
import numpy as np

from ...solvers.errors import FootageError, SceneError, SolverInputError
from ...solvers.plate.grade import CharacterGrade, identity_grade
from ...solvers.plate.lighting import LightingEstimate
from .lighting import OWNER_KEY, owned

TREE_NAME = "doasido composite"
#: The Box Mask node that limits the shadow multiply to the rendered region.
REGION_NODE = "Rendered region"
#: The character's Color Balance (ASC-CDL) node: the black lift, then the grade (:func:`set_character_grade`).
GRADE_NODE = "Match plate blacks"
#: The character's highlight roll-off (RGB Curves after the grade): linear light up to about 0.5 passes
#: nearly unchanged, more rolls off towards 0.945 (sRGB 248, under the 250 that counts as blown) at
#: ROLLOFF_WHITE: a sunlit foot or hand keeps its shading instead of clipping (the plate is not touched).
ROLLOFF_NODE = "Highlight roll-off"
ROLLOFF_WHITE = 4.0
ROLLOFF_POINTS = ((0.0, 0.0), (0.1, 0.4), (0.2, 0.7), (0.35, 0.85), (0.6, 0.925), (1.0, 0.945))
SHADOW_MODES = ("pass", "alpha")


def _first_frame_number(path: Path):
    m = re.search(r"(\d+)$", path.stem)
    return int(m.group(1)) if m else None


def build_compositor(
    scene,
    plate_first_frame_path,
    n_frames,
    *,
    lighting: LightingEstimate | None = None,
    shadow="pass",
    exposure_ev=0.0,
):
    """Build (or rebuild) doasido's compositor tree: render over the plate sequence, graded to match it.

    Graph::

        plate Image (sequence) → Scale (render size) → × min(Shadow Catcher, 1) ──→ AlphaOver.Background
                       (multiplied only inside the "Rendered region" Box Mask)
        Render Layers.Image → To Straight → Colour Balance (CDL) → RGB Curves (roll-off) → Exposure
                                                                              ──────→ AlphaOver.Foreground
        AlphaOver (straight alpha) → Group Output "Image"

    The colour balance lifts the character's blacks to the plate's (``lighting.black_rgb``: offset b,
    slope 1 − b, so white stays white); the light's colour and level are in the lights themselves
    (:func:`.composite_lighting.apply_lighting`). The transfer then puts its grade on that node
    (:func:`set_character_grade`: exposure and contrast from the source actor, colour from the target
    footage, ``solvers.plate.grade``). ``exposure_ev`` is a manual trim on the character only.

    Scene frame ``scene.frame_start + i`` shows the plate's ``i``-th file (the number in the first file's
    name is honoured); after ``n_frames`` the last one holds. The tree is the datablock marked as
    doasido's (``TREE_NAME``): re-running clears and refills it; other compositor trees are untouched,
    but the scene's ``compositing_node_group`` is set to this one.

    Args:
        scene: the ``bpy.types.Scene`` (Cycles; :func:`.composite.setup_render` first).
        plate_first_frame_path: the first file of the plate image sequence (PNG/JPEG).
        n_frames: number of plate frames.
        lighting: the plate's estimate, for the black lift; None for no grade.
        shadow: "pass" (multiply the plate by the Shadow Catcher pass) or "alpha" (Combined alpha).
        exposure_ev: exposure trim of the character, stops.

    Returns:
        The ``CompositorNodeTree``.

    Raises:
        FootageError: the plate file is missing or unreadable.
        SolverInputError: bad ``n_frames`` or ``shadow``.
    """
    path = Path(plate_first_frame_path)
    if not path.is_file():
        raise FootageError(f"plate frame {path} not found: pass the first file of the image sequence")
    if int(n_frames) < 1:
        raise SolverInputError(f"n_frames {n_frames}: the plate needs at least 1 frame")
    if shadow not in SHADOW_MODES:
        raise SolverInputError(f"shadow {shadow!r}: use one of {', '.join(SHADOW_MODES)}")
    try:
        image = bpy.data.images.load(str(path), check_existing=True)
    except RuntimeError as err:
        raise FootageError(f"cannot load plate frame {path}: {err}") from None
    image.source = "SEQUENCE"
    image.colorspace_settings.name = "sRGB"
    first = _first_frame_number(path)

    tree = owned(bpy.data.node_groups, "tree")
    if tree is None:
        tree = bpy.data.node_groups.new(TREE_NAME, "CompositorNodeTree")
        tree[OWNER_KEY] = "tree"
    tree.nodes.clear()
    tree.interface.clear()
    tree.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    links = tree.links
    plate = _new_node(tree, "CompositorNodeImage", "Plate", -900, 300)
    plate.image = image
    plate.frame_start = scene.frame_start
    plate.frame_duration = int(n_frames)
    plate.frame_offset = (first - 1) if first is not None else 0
    plate.use_cyclic = False
    plate.use_auto_refresh = True
    scale = _new_node(tree, "CompositorNodeScale", "Plate to render size", -650, 300)
    scale.inputs["Type"].default_value = "Render Size"
    scale.inputs["Frame Type"].default_value = "Stretch"
    links.new(plate.outputs["Image"], scale.inputs["Image"])
    background = scale.outputs["Image"]

    rl = _new_node(tree, "CompositorNodeRLayers", "Render", -900, -100)
    rl.scene = scene
    scene.view_layers[0].cycles.use_pass_shadow_catcher = shadow == "pass"
    rl.layer = scene.view_layers[0].name
    if shadow == "pass":
        background = _shadow_multiply(tree, rl, background)
    character = _graded_character(tree, rl, lighting, exposure_ev)

    over = _new_node(tree, "CompositorNodeAlphaOver", "Render over plate", 100, 100)
    over.inputs["Straight Alpha"].default_value = True
    links.new(background, over.inputs["Background"])
    links.new(character, over.inputs["Foreground"])
    out = _new_node(tree, "NodeGroupOutput", "Output", 350, 100)
    links.new(over.outputs["Image"], out.inputs["Image"])
    scene.compositing_node_group = tree
    sync_region_mask(scene, tree)
    return tree


def _new_node(tree, kind, name, x, y):
    n = tree.nodes.new(kind)
    n.name = n.label = name
    n.location = (x, y)
    return n


def _shadow_multiply(tree, rl, background):
    """The plate socket ``background`` × min(Shadow Catcher, 1) inside the "Rendered region"; its output."""
    links = tree.links
    clamp = _new_node(tree, "ShaderNodeMix", "Shadow ≤ 1", -650, 50)
    clamp.data_type = "RGBA"
    clamp.blend_type = "DARKEN"
    _set_input(clamp, "Factor_Float", 1.0)
    links.new(rl.outputs["Shadow Catcher"], _input(clamp, "A_Color"))
    _set_input(clamp, "B_Color", (1.0, 1.0, 1.0, 1.0))
    mul = _new_node(tree, "ShaderNodeMix", "Plate × shadow", -400, 250)
    mul.data_type = "RGBA"
    mul.blend_type = "MULTIPLY"
    # Outside a render border the Shadow Catcher pass is 0: only multiply inside the rendered region.
    region = _new_node(tree, "CompositorNodeBoxMask", REGION_NODE, -650, 500)
    links.new(region.outputs["Mask"], _input(mul, "Factor_Float"))
    links.new(background, _input(mul, "A_Color"))
    links.new(_output(clamp, "Result_Color"), _input(mul, "B_Color"))
    return _output(mul, "Result_Color")


def _graded_character(tree, rl, lighting, exposure_ev):
    """Render Layers' image in straight alpha, blacks lifted to the plate's, exposure trimmed; its output."""
    links = tree.links
    straight = _new_node(tree, "CompositorNodePremulKey", "To straight", -650, -150)
    straight.inputs["Type"].default_value = "To Straight"
    links.new(rl.outputs["Image"], straight.inputs["Image"])
    grade = _new_node(tree, "CompositorNodeColorBalance", GRADE_NODE, -400, -150)
    grade.inputs["Type"].default_value = "Offset/Power/Slope (ASC-CDL)"
    _set_cdl(grade, identity_grade(None if lighting is None else lighting.black_rgb))
    links.new(straight.outputs["Image"], grade.inputs["Image"])
    rolloff = _new_node(tree, "CompositorNodeCurveRGB", ROLLOFF_NODE, -275, -300)
    _set_rolloff(rolloff)
    links.new(grade.outputs["Image"], rolloff.inputs["Image"])
    expo = _new_node(tree, "CompositorNodeExposure", "Exposure trim", -150, -150)
    expo.inputs["Exposure"].default_value = float(exposure_ev)
    links.new(rolloff.outputs["Image"], expo.inputs["Image"])
    return expo.outputs["Image"]


def _set_rolloff(node):
    """The highlight roll-off curve: linear light 0..ROLLOFF_WHITE onto 0..ROLLOFF_POINTS[-1], flat beyond."""
    node.inputs["White Level"].default_value = (ROLLOFF_WHITE, ROLLOFF_WHITE, ROLLOFF_WHITE, 1.0)
    mapping = node.mapping
    mapping.extend = "HORIZONTAL"
    curve = mapping.curves[3]  # "C", applied to all channels
    while len(curve.points) > 2:
        curve.points.remove(curve.points[1])
    curve.points[0].location = ROLLOFF_POINTS[0]
    curve.points[1].location = ROLLOFF_POINTS[-1]
    for p in ROLLOFF_POINTS[1:-1]:
        curve.points.new(*p)
    mapping.update()


def rolloff_lut(samples=2049):
    """The roll-off as Blender evaluates it: ((K,) linear inputs 0..ROLLOFF_WHITE, (K,) outputs) for numpy.

    Verified on bpy 5.0.1 against a compositor render of a linear ramp (0–6, three channels): the node
    applies ``curve(x / white)`` per channel, within 3e-5.
    """
    tree = bpy.data.node_groups.new("doasido roll-off probe", "CompositorNodeTree")
    try:
        node = tree.nodes.new("CompositorNodeCurveRGB")
        _set_rolloff(node)
        mapping = node.mapping
        mapping.initialize()
        xs = np.linspace(0.0, 1.0, samples)
        ys = np.array([mapping.evaluate(mapping.curves[3], float(x)) for x in xs])
    finally:
        bpy.data.node_groups.remove(tree)
    return xs * ROLLOFF_WHITE, ys


def _set_cdl(node, grade: CharacterGrade):
    """The Color Balance node's ASC-CDL inputs from ``grade`` (Base 1 / 0, the grade in Color)."""
    _set_input(node, "Base Offset", 0.0)
    _set_input(node, "Color Offset", (*(float(x) for x in grade.offset_rgb), 1.0))
    _set_input(node, "Base Slope", 1.0)
    _set_input(node, "Color Slope", (*(float(x) for x in grade.slope_rgb), 1.0))
    _set_input(node, "Base Power", 1.0)
    _set_input(node, "Color Power", (*(float(grade.power),) * 3, 1.0))


def set_character_grade(scene, grade: CharacterGrade):
    """Put ``grade`` (``solvers.plate.grade``) on the character's Color Balance node of doasido's tree.

    Raises:
        SceneError: the tree or its grade node is missing (run :func:`build_compositor` first).
    """
    tree = owned(bpy.data.node_groups, "tree")
    node = None if tree is None else tree.nodes.get(GRADE_NODE)
    if node is None:
        raise SceneError("doasido's compositor has no character grade node: run build_compositor first")
    _set_cdl(node, grade)


def sync_region_mask(scene, tree=None):
    """Fit the compositor's "Rendered region" mask to the scene's render border (all of it if none).

    :func:`.composite.render_video` and :func:`.composite_border.fit_render_border` call this; call it
    after changing the border by hand before rendering some other way. The mask is one pixel inside
    the border on each side. Box Mask sizes are relative to the image *width* in both directions
    (checked on 5.0.1).
    """
    tree = tree or owned(bpy.data.node_groups, "tree")
    region = tree.nodes.get(REGION_NODE) if tree is not None else None
    if region is None:
        return
    r = scene.render
    pct = r.resolution_percentage / 100.0
    w, h = max(r.resolution_x * pct, 1.0), max(r.resolution_y * pct, 1.0)
    if r.use_border:
        x0, x1 = r.border_min_x + 1.0 / w, r.border_max_x - 1.0 / w
        y0, y1 = r.border_min_y + 1.0 / h, r.border_max_y - 1.0 / h
        region.inputs["Position"].default_value = ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
        region.inputs["Size"].default_value = (max(x1 - x0, 0.0), max(y1 - y0, 0.0) * h / w)
    else:
        region.inputs["Position"].default_value = (0.5, 0.5)
        region.inputs["Size"].default_value = (4.0, 4.0)


def _socket(sockets, node, identifier):
    for s in sockets:
        if s.identifier == identifier:
            return s
    raise SceneError(
        f"node '{node.bl_idname}' has no socket '{identifier}' (Blender {bpy.app.version_string})"
    )


def _input(node, identifier):
    """An input socket by identifier (names repeat: ShaderNodeMix has three "A" inputs)."""
    return _socket(node.inputs, node, identifier)


def _output(node, identifier):
    return _socket(node.outputs, node, identifier)


def _set_input(node, identifier, value):
    _input(node, identifier).default_value = value


def final_socket(tree):
    """The socket feeding the tree's Group Output: the finished composite.

    Raises:
        SceneError: the tree has no linked output.
    """
    out = next((n for n in tree.nodes if n.bl_idname == "NodeGroupOutput"), None)
    if out is None or not out.inputs[0].is_linked:
        raise SceneError(f"compositor '{tree.name}' has no output image: run build_compositor again")
    return out.inputs[0].links[0].from_socket
