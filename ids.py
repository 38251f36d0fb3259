"""Every ``bl_idname`` of doasido, in one place.

Operators are ``doasido.<verb>``; Python class names are ``DOASIDO_OT_<verb>``.
"""

OP_ADD_BODY = "doasido.add_body"
OP_SET_BODY_HEIGHT = "doasido.set_body_height"
OP_RESET_BODY_SHAPE = "doasido.reset_body_shape"
OP_APPLY_DEMO_POSE = "doasido.apply_demo_pose"
OP_IMPORT_SOURCE_VIDEO = "doasido.import_source_video"
OP_IMPORT_BVH = "doasido.import_bvh"
OP_EXPORT_BVH = "doasido.export_bvh"
OP_EXPORT_FBX = "doasido.export_fbx"
OP_ESTIMATE_MOTION = "doasido.estimate_motion"
OP_ADD_CONTACT = "doasido.add_contact"
OP_DETECT_CONTACTS = "doasido.detect_contacts"
OP_RETARGET = "doasido.retarget"
OP_BUILD_TARGET = "doasido.build_target"
OP_RUN_ALL = "doasido.run_all"
OP_OPEN_REPORT = "doasido.open_report"
OP_LOAD_OVERLAY = "doasido.load_overlay"

PT_MAIN = "DOASIDO_PT_main"
PT_BODY = "DOASIDO_PT_body"
PT_SETUP = "DOASIDO_PT_setup"
PT_SOURCE = "DOASIDO_PT_source"
PT_RETARGET = "DOASIDO_PT_retarget"
PT_TARGET = "DOASIDO_PT_target"
PT_TRANSFER = "DOASIDO_PT_transfer"
UL_CONTACTS = "DOASIDO_UL_contacts"

#: Sidebar tab of the 3D viewport.
PANEL_CATEGORY = "Do As I Do"
