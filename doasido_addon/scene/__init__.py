"""Scene building, stage by stage: what each user action puts into the Blender scene.

:mod:`.bridge` moves arrays between bpy and numpy (foreach_get/set), :mod:`.body` builds and poses the
body armature and mesh, :mod:`.footage` imports the source video behind a matching camera,
:mod:`.motion` runs the source motion estimate and keys the Source, :mod:`.mocap` imports and exports
BVH/FBX, :mod:`.target` builds the Target character, :mod:`.retarget` places contact empties and keys
the retargeted Target.
"""
