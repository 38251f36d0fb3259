"""Retargeting (paper §3.4): the source motion onto the target body, contacts kept.

:mod:`.contacts` detects foot and hand contacts, :mod:`.support` the surfaces under them, and
:mod:`.constraint` is what a contact asks of a joint; :mod:`.spacetime` is the windowed eq. 4–6
solver (source angles, per-frame displacements, contact constraints) and :mod:`.spacetime_window` one
window's problem and its solve.
"""
