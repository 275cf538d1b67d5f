"""The grasp schedule: its phase durations (:class:`GraspSchedule`) and the per-step TCP actions
it turns a grasp point into (:func:`schedule_action`), shared by the scripted expert and the EAM
action head; and the pick-and-place primitive's (:class:`PickPlaceSchedule`, :func:`pick_place_action`)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# Control rate of the env (Hz) and the rate the grasp schedule's step counts are given at.
DEFAULT_FPS = 10

GRIPPER_OPEN = 0.0
GRIPPER_CLOSED = 1.0


@dataclass
class GraspSchedule:
    """Fixed-duration hover / descend / close / lift / hold schedule, in control steps at :data:`DEFAULT_FPS`.

    The scripted expert and the EAM action head both turn one grasp point into per-step actions
    through :func:`schedule_action`, so demonstrations and policy rollouts execute exactly the
    same motion.

    Heights are TCP heights above the table top (base-frame z), metres.
    """

    hover_height_m: float = 0.12
    lift_height_m: float = 0.22
    approach_steps: int = 16
    descend_steps: int = 6
    close_steps: int = 6
    lift_steps: int = 9
    hold_steps: int = 4

    def scaled_to_fps(self, fps: int) -> GraspSchedule:
        """The same motion at another control rate, Hz (the step counts above are at :data:`DEFAULT_FPS`)."""
        k = fps / DEFAULT_FPS
        steps = ("approach_steps", "descend_steps", "close_steps", "lift_steps", "hold_steps")
        return replace(self, **{name: max(1, round(getattr(self, name) * k)) for name in steps})

    @property
    def total_steps(self) -> int:
        """Control steps of the whole schedule."""
        return self.approach_steps + self.descend_steps + self.close_steps + self.lift_steps + self.hold_steps


def schedule_action(schedule: GraspSchedule, step: int, grasp_xyz_yaw: np.ndarray) -> np.ndarray:
    """The 5-D action [x, y, z, yaw, gripper] (base frame, m, rad, 0 open..1 closed) at ``step``.

    Each phase holds one waypoint; the env moves the TCP there along a straight line under its
    speed limit, so a phase of constant action *is* a straight-line path.

    Example:
        >>> schedule_action(GraspSchedule(), 0, np.array([0.5, 0.0, 0.02, 0.0]))
        array([0.5 , 0.  , 0.12, 0.  , 0.  ], dtype=float32)
    """
    x, y, z, yaw = (float(v) for v in grasp_xyz_yaw)
    s = schedule
    t1 = s.approach_steps
    t2 = t1 + s.descend_steps
    t3 = t2 + s.close_steps
    if step < t1:
        wp = (x, y, s.hover_height_m, yaw, GRIPPER_OPEN)
    elif step < t2:
        wp = (x, y, z, yaw, GRIPPER_OPEN)
    elif step < t3:
        wp = (x, y, z, yaw, GRIPPER_CLOSED)
    else:
        wp = (x, y, s.lift_height_m, yaw, GRIPPER_CLOSED)
    return np.asarray(wp, dtype=np.float32)


@dataclass
class PickPlaceSchedule:
    """One pick-and-place primitive's fixed-duration schedule, in control steps at :data:`DEFAULT_FPS`.

    Pick: approach (to the hover height above the pick), descend, close, lift (to the transport
    height); place: transport (at that height to above the place), lower (to ``pre_place_m`` above
    it), set down, open, retreat (``retreat_m`` above the place). The scripted pick-and-place expert
    plays it through :func:`pick_place_action`; a policy that executes its predicted pick and place
    the same way moves exactly as the demonstrations. Heights are TCP heights, base-frame z above the
    table top, metres; the transport height keeps a held cube's bottom above a 3-cube pyramid.
    """

    hover_height_m: float = 0.12
    transport_height_m: float = 0.22
    pre_place_m: float = 0.03
    retreat_m: float = 0.10
    approach_steps: int = 16
    descend_steps: int = 6
    close_steps: int = 6
    lift_steps: int = 9
    transport_steps: int = 24
    settle_steps: int = 6
    lower_steps: int = 10
    set_down_steps: int = 4
    open_steps: int = 4
    retreat_steps: int = 6
    # After the last primitive: the gripper waits, open, above the result while the env judges it.
    final_hold_steps: int = 8

    PHASES = ("approach", "descend", "close", "lift", "transport", "settle", "lower", "set_down", "open", "retreat")

    def scaled_to_fps(self, fps: int) -> PickPlaceSchedule:
        """The same motion at another control rate, Hz (the step counts above are at :data:`DEFAULT_FPS`)."""
        k = fps / DEFAULT_FPS
        steps = [f"{p}_steps" for p in self.PHASES] + ["final_hold_steps"]
        return replace(self, **{name: max(1, round(getattr(self, name) * k)) for name in steps})

    @property
    def primitive_steps(self) -> int:
        """Control steps of one primitive (without the final hold)."""
        return sum(getattr(self, f"{p}_steps") for p in self.PHASES)

    def place_starts_at(self) -> int:
        """The primitive's first step that needs the place (the first transport step)."""
        return self.approach_steps + self.descend_steps + self.close_steps + self.lift_steps

    def lower_starts_at(self) -> int:
        """The primitive's first step of the lowering onto the place."""
        return self.place_starts_at() + self.transport_steps + self.settle_steps

    def total_steps(self, primitives: int) -> int:
        """Control steps of ``primitives`` primitives and the final hold."""
        return primitives * self.primitive_steps + self.final_hold_steps


def pick_place_action(schedule: PickPlaceSchedule, step: int, pick_xyz_yaw: np.ndarray,
                      place_xyz_yaw: np.ndarray | None) -> np.ndarray:
    """The 5-D action [x, y, z, yaw, gripper] (base frame, m, rad, 0 open..1 closed) at ``step`` of a
    primitive (``step`` >= ``primitive_steps``: the final hold above the place).

    ``pick_xyz_yaw`` / ``place_xyz_yaw``: the TCP poses at which the gripper closes and opens;
    ``place_xyz_yaw`` may be None before :meth:`PickPlaceSchedule.place_starts_at`. Most phases hold
    one waypoint, a straight line under the env's speed limits (as :func:`schedule_action`); the
    transport and the lowering move their waypoint from the previous one to the next with a smooth
    (half-cosine) profile, because a held object slips in the fingers when the TCP starts or stops
    at full speed.
    """
    s = schedule
    px, py, pz, pyaw = (float(v) for v in pick_xyz_yaw)
    ends = np.cumsum([getattr(s, f"{p}_steps") for p in s.PHASES])
    i = int(np.searchsorted(ends, step, side="right")) if step < ends[-1] else len(s.PHASES) - 1
    phase = s.PHASES[i]
    if phase in ("approach", "descend", "close", "lift"):
        z = {"approach": s.hover_height_m, "lift": s.transport_height_m}.get(phase, pz)
        return np.asarray((px, py, z, pyaw, GRIPPER_OPEN if phase in ("approach", "descend") else GRIPPER_CLOSED),
                          dtype=np.float32)
    if place_xyz_yaw is None:
        raise ValueError(f"step {step} ({phase}) needs the place pose")
    qx, qy, qz, qyaw = (float(v) for v in place_xyz_yaw)
    above = np.array([qx, qy, s.transport_height_m, qyaw])
    if phase in ("transport", "lower"):
        n = getattr(s, f"{phase}_steps")
        k = 0.5 - 0.5 * np.cos(np.pi * (step - (ends[i] - n) + 1) / n)
        start = np.array([px, py, s.transport_height_m, pyaw]) if phase == "transport" else above
        end = above if phase == "transport" else np.array([qx, qy, qz + s.pre_place_m, qyaw])
        return np.asarray((*(start + k * (end - start)), GRIPPER_CLOSED), dtype=np.float32)
    if phase == "settle":
        return np.asarray((*above, GRIPPER_CLOSED), dtype=np.float32)
    z = {"retreat": qz + s.retreat_m}.get(phase, qz)
    grip = GRIPPER_OPEN if phase in ("open", "retreat") else GRIPPER_CLOSED
    return np.asarray((qx, qy, z, qyaw, grip), dtype=np.float32)
