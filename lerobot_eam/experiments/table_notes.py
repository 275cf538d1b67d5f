"""The explanatory notes an experiment's table carries under it (:mod:`.tables` chooses which)."""

REUSED_NOTE = (
    "\\* at least one replicate's checkpoint came from the shared cache (trained by an earlier invocation or "
    "another experiment with the same dataset and training config); its training time is the one recorded "
    "when it was trained (the run JSONs hold the machine and thread count of each training)."
)
YAW_NOTE = (
    "Rows without yaw errors come from evaluations that predate the yaw condition of is_reached / is_aimed: "
    "EAM predicted (x, y) only and "
    "grasped with a fixed yaw of 0 (gripper fingers closing across the vertical rectangle's short side). A rotated "
    "rectangle could therefore be *reached* (the thesis' metric: TCP inside the grasp region when the gripper "
    "closes) and still not be lifted: under rotation, is_success measures that fixed-yaw limitation, not the "
    "accuracy of the map."
)
YAW_METRIC_NOTE = (
    "is_reached and is_aimed also require the grasp yaw (the TCP's, resp. the commanded one) within the env's "
    "`yaw_tolerance_deg` of the object's, modulo its grasp symmetry (a half turn for the rectangle, a quarter "
    "turn for the cube): a fixed-yaw policy on rotated objects is reached / aimed only where the rotation is "
    "within the tolerance. Yaw errors: median over a replicate's episodes, then summarized over replicates."
)
