"""Geometry of a grasp: the target objects' sizes, the parallel-jaw gripper's opening and finger
width, and the grasp height and grasp region they give.

Sizes are half extents along the object's own x, y, z axes, metres; heights are base-frame z above
the table top (the table top is z = 0).
"""

from __future__ import annotations

import math

# Half extents (object x, y, z) in metres. "rect": long axis along object x, so at yaw 0 it lies
# along base x = the image's vertical axis ("vertical rectangle" of the thesis).
OBJECT_HALF_SIZES_M = {
    "cube": (0.02, 0.02, 0.02),
    "rect": (0.045, 0.015, 0.02),
}
# Lowest TCP height of a grasp: the finger tips reach ~7 mm below the TCP and must clear the table.
MIN_GRASP_HEIGHT_M = 0.012
# Span of the open parallel-jaw gripper (both fingers at their joint limit), metres.
GRIPPER_OPENING_M = 0.08
# Width of a finger pad along the TCP's x axis (across the closing direction), metres.
FINGER_WIDTH_M = 0.02
# The grasp region's inset from the edges of the object's top face, metres.
GRASP_REGION_INSET_M = 0.005
# ``object_height="random"``: the target's height is drawn uniformly from this range per episode,
# metres; a fixed ``object_height`` must lie in it too. The lower end keeps the finger pads on the
# object with the TCP at MIN_GRASP_HEIGHT_M, the upper end keeps the open fingers above the object's
# top at the schedule's hover height (``GraspSchedule.hover_height_m``).
OBJECT_HEIGHT_RANGE_M = (0.02, 0.10)
# Largest ``size_jitter``: at 0.4 the widest side the fingers close across (cube 4 cm x 1.4, rectangle
# width 3 cm x 1.4) is 5.6 cm, leaving 1.2 cm of clearance on each side inside GRIPPER_OPENING_M,
# and a rectangle stays longer than wide (9 cm x 0.6 > 3 cm x 1.4), so its long axis and grasp yaw
# stay defined.
MAX_SIZE_JITTER = 0.4
MIN_FINGER_CLEARANCE_M = 0.012


def grasp_height_for(object_half_height_m: float) -> float:
    """TCP height at which to grasp a box of that half height standing on the table, base-frame z
    above the table top, metres: its mid height, never below :data:`MIN_GRASP_HEIGHT_M` (the finger
    tips reach below the TCP and must clear the table)."""
    return max(float(object_half_height_m), MIN_GRASP_HEIGHT_M)


def grasp_region_half_for(obj: str, object_half_size_m) -> tuple[float, float]:
    """Half extents (along object x, y) of the grasp region of a box of those half extents, object
    frame, metres: the top face inset by :data:`GRASP_REGION_INSET_M`, along a rectangle's long axis
    by half a finger's width (:data:`FINGER_WIDTH_M`) instead, so that both fingers land on the
    object. ``obj`` is ``"cube"`` or ``"rect"``."""
    hx, hy = float(object_half_size_m[0]), float(object_half_size_m[1])
    if obj == "rect":
        return hx - FINGER_WIDTH_M / 2, hy - GRASP_REGION_INSET_M
    return hx - GRASP_REGION_INSET_M, hy - GRASP_REGION_INSET_M


def object_frame_offset_m(px: float, py: float, x: float, y: float, yaw: float) -> tuple[float, float]:
    """Base-frame point (px, py) in the frame of an object at base-frame pose (x, y, yaw): its offset
    (u along the object's x axis, v along its y axis) from the object's centre, metres, as
    :func:`grasp_region_half_for` bounds it."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = px - x, py - y
    return c * dx + s * dy, -s * dx + c * dy
