"""The transfer's bpy-free pieces: its report, its cache records, its output size.

:mod:`.report` assembles the transfer's ``report.json`` (and its warnings and summaries) from the stages'
numbers; :mod:`.records` writes and reads the stages' cached records atomically (JSON, ``.npz``, PNG);
:mod:`.frames` sizes the output. The stages themselves, which drive Blender, are in
``doasido_addon/transfer*.py``.
"""
