"""What a viewer sees, measured on the output frames.

:mod:`.measures`: consecutive-frame SSIM, missed detections, foot skate, limb agreement with the source.
"""
