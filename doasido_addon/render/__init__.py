"""Rendering and compositing: stills, the character over the plate, the video files.

:mod:`.still` renders bodies on a floor; :mod:`.lighting` places the sun and shadow catcher from the
plate's lighting estimate, :mod:`.nodes` builds the compositor node graph, :mod:`.border` fits the
per-frame render border, :mod:`.composite` sets up and renders the composited video, :mod:`.encode`
turns PNG sequences into H.264.
"""
