"""The end-to-end transfer (Run All and ``batch.py transfer``): stages over one typed state.

:mod:`.job` is the driver (settings, outputs, the stage table, ``TransferJob``), :mod:`.state` the
typed ``TransferState`` the stages read and write, :mod:`.stages` the import, estimate, target,
contacts, retarget, plate and quality stages, :mod:`.render` the render and encode stages,
:mod:`.keys` every cache key, :mod:`.blend` the self-contained .blend.
"""
