"""Removing the source actor (paper §3.5): the clean background plate behind the character.

:mod:`.frames`: the frame and mask sequences, the footage read at the plate's size, input checks.
:mod:`.masks`: actor masks from the person segmentation and the projected source body.
:mod:`.build`: the masked temporal median (global or windowed), never-seen pixels inpainted.
:mod:`.inpaint`: exemplar (and OpenCV) inpainting, and scores of a fill.
:mod:`.camera`: camera motion measured on the background (a moving camera smears the plate).
:mod:`.sequence`: the plate image sequence in the cache, its key, the footage kept outside the actor.
:mod:`.lighting`: the plate's global light (colour, ambient, one sun, black lift) for the render.
:mod:`.blend`: the optional Poisson blending of the rendered character into the plate.
:mod:`.grade`: the character's lights and compositor grade, from the source actor's luminance and the
target footage's colour (issue #15).
"""
