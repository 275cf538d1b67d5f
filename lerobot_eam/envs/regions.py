"""Spawn regions of the env's objects (``PandaGraspConfig.region``): named image regions or a box.

Boxes are (x_min, x_max, y_min, y_max), base frame, metres.
"""

from __future__ import annotations

from lerobot_eam.workspace import Workspace

NAMED_REGIONS = ("full", "lower20", "left", "right")


def region_box_m(region: str, ws: Workspace) -> tuple[float, float, float, float]:
    """The spawn region ``region`` of workspace ``ws`` as (x_min, x_max, y_min, y_max), base frame, metres.

    Named regions are defined in image terms (camera yaw 0: image up = +x, image left = +y):
    ``full``, ``lower20`` (the lower 20 % of the image, the strip nearest the robot), ``left``,
    ``right``; ``box:x_min,x_max,y_min,y_max`` is a box in metres inside the workspace.
    """
    x0, x1, y0, y1 = ws.x_min_m, ws.x_max_m, ws.y_min_m, ws.y_max_m
    cy = 0.5 * (y0 + y1)
    if region == "full":
        return (x0, x1, y0, y1)
    if region == "lower20":
        return (x0, x0 + 0.2 * (x1 - x0), y0, y1)
    if region == "left":
        return (x0, x1, cy, y1)
    if region == "right":
        return (x0, x1, y0, cy)
    if region.startswith("box:"):
        try:
            bx0, bx1, by0, by1 = (float(v) for v in region[4:].split(","))
        except ValueError:
            raise ValueError(f"region {region!r}: a custom box is 'box:x_min,x_max,y_min,y_max' in metres") from None
        if not (bx0 < bx1 and by0 < by1):
            raise ValueError(f"region {region!r}: need x_min < x_max and y_min < y_max")
        if not (ws.contains(bx0, by0) and ws.contains(bx1, by1)):
            raise ValueError(f"region {region!r} is not inside the workspace x [{x0}, {x1}] m, y [{y0}, {y1}] m")
        return (bx0, bx1, by0, by1)
    raise ValueError(f"region must be one of {NAMED_REGIONS} or 'box:x_min,x_max,y_min,y_max', got {region!r}")
