"""Reading and writing: footage and its cache, BVH, OpenSim mocap files, body-model .npz, cache keys.

:mod:`.video` decodes footage into the frame cache, :mod:`.bvh` reads and writes BVH motion,
:mod:`.bvh_retarget` retargets it onto our SMPL-24 skeleton, :mod:`.opensim` reads .trc marker and
.mot/.sto force-plate files, :mod:`.npz` reads a pickle-free .npz with required keys, :mod:`.cache_key` builds
machine-independent keys (quantised numbers, code digests), :mod:`.cache_job` is the step-job base
and the temporary folder a cache folder is built in, :mod:`.atomic` writes an output file (or fills a
temporary folder beside it) so that it appears whole or not at all.
"""
