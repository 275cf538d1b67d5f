"""Finger pads and a firmer grip for the pick-and-place scenes (:class:`~lerobot_eam.envs.scene.SceneSpec`
``finger_pads``); grasp scenes do not use them and stay as they were.

Why: the stock Panda fingers (gymnasium-robotics) collide through crossed capsules whose ends touch a
flat face at a few points that appear and vanish as the object shifts, with a torsional friction of
0.5 m, and squeeze with 7.5 N on a 3 cm rectangle: the end of the lift and the transport's wrist turn
then kick and spin a held rectangle in the fingers until it drops. Frames and units: each finger
body's frame, metres (x across the finger, y its closing axis, z along the finger towards the tip).
"""

from __future__ import annotations

import mujoco

# The torsional coefficient is a length: 0.5 m bounds the torque at 0.5 N m per newton pressed, where a
# centimetre-sized contact patch gives ~0.005 m. A flat box on each inner face, like the real Panda's
# rubber pads, holds a box over a face contact (4 corners); it stands PAD_PROUD_M proud of the
# capsules (more than a 34 N squeeze sinks it into the soft contact), so they touch only a tilted object.
# Finger frame (both fingers): x across the finger, y towards the other finger's side mirrored (the
# left finger's inner face looks along -y), z along the finger, the TCP at z = FINGER_TCP_Z_M.
FINGER_TCP_Z_M = 0.0875
FINGER_CAPSULE_INNER_Y_M = -0.001  # the tip row's inner surface (0.006 - 0.007 m) in the left finger's frame
PAD_PROUD_M = 0.0025
PAD_HALF_M = (0.009, 0.002, 0.0125)  # 18 mm across, 25 mm along the finger (x, y half thickness, z)
PAD_CENTRE_Z_M = FINGER_TCP_Z_M - 0.0075  # from 5 mm beyond the TCP to 20 mm above it: a 4 cm object's upper half
PAD_FRICTION = (1.0, 0.005, 0.0001)  # sliding, torsional (m), rolling (m): MuJoCo's defaults


def add_finger_pads(mj_spec: mujoco.MjSpec) -> None:
    """Add a box pad ``<finger>_pad`` to each finger body of ``mj_spec`` (before compiling) and give
    every finger collision geom :data:`PAD_FRICTION`."""
    for name, side in (("panda0_leftfinger", 1.0), ("panda0_rightfinger", -1.0)):
        inner_y = side * (FINGER_CAPSULE_INNER_Y_M - PAD_PROUD_M)
        body = mj_spec.body(name)
        body.add_geom(name=f"{name}_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PAD_HALF_M),
                      pos=[0.0, inner_y + side * PAD_HALF_M[1], PAD_CENTRE_Z_M], friction=list(PAD_FRICTION),
                      condim=4, contype=1, conaffinity=0, group=3, rgba=[0.2, 0.2, 0.2, 1.0])
    for geom in mj_spec.geoms:
        # The capsules too get a physical torsional friction (touching a tilted object).
        if geom.classname.name == "panda_finger":
            geom.friction = list(PAD_FRICTION)


# Finger servo gain of pick-and-place scenes, N/m: the stock 500 N/m squeezes a 3 cm rectangle with
# 7.5 N per finger (the closed target is 0 m), too little to carry it through a turn; 2000 N/m gives
# 30-34 N on the task objects, within the stock 70 N force limit (the real Panda hand's continuous force).
FINGER_SERVO_KP = 2000.0


def stiffen_finger_servos(model: mujoco.MjModel) -> None:
    """Set both finger position servos of a compiled ``model`` to :data:`FINGER_SERVO_KP`."""
    for name in ("r_gripper_finger_joint", "l_gripper_finger_joint"):
        act = model.actuator(name).id
        model.actuator_gainprm[act, 0] = FINGER_SERVO_KP
        model.actuator_biasprm[act, 1] = -FINGER_SERVO_KP
