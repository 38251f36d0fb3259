"""Removing the source actor (paper §3.5): the clean background plate behind the character.

:mod:`.build`: actor masks, the masked temporal median, exemplar inpainting, camera motion, the plate cache.
"""
