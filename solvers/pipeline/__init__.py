"""The transfer's bpy-free pieces: its jobs, its report, its cache records, its output size.

:mod:`.jobs` is the worker-thread job the add-on's modal helper drives, and the footage-cache frame
reader; :mod:`.pose_pass` tracks the person through the pose cache; :mod:`.source_motion` is the Source
motion job (tracking, eq. 1, eq. 3) and :mod:`.target_build` the Target character job (decode, track,
check, shape, texture, face), each given the body model by its caller. :mod:`.report` assembles the
transfer's ``report.json`` (and its warnings and summaries) from the stages' numbers; :mod:`.records`
writes and reads the stages' cached records atomically (JSON, ``.npz``, PNG); :mod:`.frames` sizes the
output. The stages themselves, which drive Blender, are in ``doasido_addon/transfer/``.
"""
