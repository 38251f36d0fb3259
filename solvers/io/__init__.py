"""Reading and writing: footage and its cache, BVH, cache keys.

:mod:`.video` decodes footage into the frame cache, :mod:`.bvh` reads and writes BVH motion,
:mod:`.cache_key` builds machine-independent keys (quantised numbers, code digests).
"""
