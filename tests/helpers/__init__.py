"""Helpers shared by tests/unit and tests/blender instead of copies in each test module.

Imported as ``tests.helpers.<module>`` (the repository root is on ``sys.path`` through pyproject's
``pytest.ini_options.pythonpath``). No module imports bpy at import time: ``clips``, ``bvh``, ``rigs``,
``targets`` and ``images`` use the bpy-free ``solvers`` package (so a file they write reads the same in
either tier); ``ui`` imports bpy only where a fake checks a name against it, and ``scenes`` and ``batch``
serve tests/blender alone (``scenes`` needs the checkout loaded as ``doasido``).
"""
