"""Blender glue of doasido: properties, preferences, panels, the headless CLI, and a subpackage per stage.

``scene/`` (scene building and the bpy⇄numpy bridge), ``render/`` (stills, compositor, video files),
``transfer/`` (the end-to-end job); ``batch.py`` is the headless CLI.

Everything that touches bpy lives here or in ``operators/``; the numerical work is in ``solvers/``.
Blender world space is Z up, metres; a body's armature object carries ``T_world_from_body``
(a +90° turn about X, so body-space Y up becomes world Z up, plus the placement on the floor).
"""
