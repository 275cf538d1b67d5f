"""Dataset features of the velocity task (thesis chapters 5-6), shared by its expert and its policy.

A ``python -m datasets_gen --expert velocity`` dataset holds, besides LeRobot's observation and
``action`` features (``action`` stays the env's absolute TCP target [x, y, z, yaw, gripper]),
the labels below. They are not observations: the ``cnn_lstm`` policy trains on them and never
reads them at inference.

All vectors are in the robot base frame. Velocities are those of the demonstrated TCP motion
between this frame and the next, in m/s and rad/s.
"""

from __future__ import annotations

# [vx, vy, vz] m/s and [wx, wy, wz] rad/s of the TCP; the gripper stays perpendicular to the
# table, so wx = wy = 0 in every demonstration.
VELOCITY_KEY = "velocity"
VELOCITY_NAMES = ["vx", "vy", "vz", "wx", "wy", "wz"]

# 1.0 once the TCP is within grasping distance of its grasp point (the thesis' distance sensor),
# else 0.0.
STOP_KEY = "stop"
# That grasping distance, metres (TCP to grasp point): the velocity expert's default
# (lerobot_eam/velocity_expert.py says why this value).
DEFAULT_STOP_DISTANCE_M = 0.01
STOP_NAMES = ["stop"]

# Auxiliary outputs of the thesis' network (not in its loss weighting beyond MSE): the target
# object's centre and the TCP position, metres.
OBJECT_POSITION_KEY = "object_position"
EE_POSITION_KEY = "ee_position"
POSITION_NAMES = ["x", "y", "z"]

VELOCITY_LABEL_FEATURES = {
    VELOCITY_KEY: {"dtype": "float32", "shape": (6,), "names": VELOCITY_NAMES},
    STOP_KEY: {"dtype": "float32", "shape": (1,), "names": STOP_NAMES},
    OBJECT_POSITION_KEY: {"dtype": "float32", "shape": (3,), "names": POSITION_NAMES},
    EE_POSITION_KEY: {"dtype": "float32", "shape": (3,), "names": POSITION_NAMES},
}
