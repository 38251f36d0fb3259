"""What a viewer sees, measured on the output frames (issue #6 §4; "Do As I Do", Table 1).

Figures of the quality report, each a function with a frozen-dataclass result:

:mod:`.frames`: consecutive-frame SSIM (temporal coherence) and missed detections (BlazePose on each
output frame on its own).
:mod:`.skate`: foot skate, the horizontal slide of joints planted on the floor.
:mod:`.limbs`: the output pose pass (the output person followed from the source person's place, in
the same pass as the missed detections) and limb agreement with the source person.
:mod:`.ssim`: the structural similarity (SSIM) and PSNR of two images, optionally masked: the one SSIM
of the project, under the consecutive-frame SSIM and the texture's quality.
:mod:`.appearance`: how the person looks per body region (median CIELAB of torso and legs, blown
highlights), and the output against the source actor's luminance and the target footage's chroma (#15).
"""
