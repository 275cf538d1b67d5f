"""Scripted pick-then-place expert for the pick-and-place tasks (``stack``, ``place``, ``pyramid``).

It plans from the simulation state, one primitive at a time (:meth:`PickPlaceEnv.expert_order`):
the pick at the start of the primitive, from where its object lies then (its centre, at its mid
height, the yaw nearest 0 among the object's symmetric ones); the place at the end of the lift,
from how the object is actually held (its offset and turn in the fingers) and where its slot is
then (:meth:`PickPlaceEnv.slots`), so that the object, not the TCP, lands on the slot. The motion is
the shared :class:`~lerobot_eam.envs.schedule.PickPlaceSchedule`: hover, descend, close, lift,
transport at a safe height, lower, set down, open, retreat.

Labels per primitive: the pick, the TCP pose [x, y, z, yaw] (base frame, m, rad) at which the
gripper closes, and the place, the TCP pose at which it opens (both the commanded poses, which the
``action`` frames of those phases hold exactly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lerobot_eam.envs.grasp_geometry import MIN_GRASP_HEIGHT_M
from lerobot_eam.envs.metrics import wrap_half_turn
from lerobot_eam.envs.pick_place import PickPlaceEnv
from lerobot_eam.envs.schedule import PickPlaceSchedule, pick_place_action
from lerobot_eam.envs.task_outcome import Slot

# The TCP opens this far above the pose that would put the object exactly on its slot, metres: the
# object drops a few millimetres instead of being pressed into its support (a held object also sags
# slightly in the fingers).
PLACE_DROP_M = 0.003


def _wrap_period(angle_rad: float, period_rad: float) -> float:
    """``angle_rad`` reduced modulo ``period_rad`` to [-period/2, period/2)."""
    return (angle_rad + period_rad / 2) % period_rad - period_rad / 2


def yaw_period_rad(half_size_m) -> float:
    """The yaw period of a box with those half extents: a quarter turn for a square footprint, else a half turn."""
    return math.pi / 2 if abs(half_size_m[0] - half_size_m[1]) < 1e-9 else math.pi


def place_yaw(slot: Slot, turn_rad: float, tcp_yaw_rad: float) -> float:
    """The TCP yaw (rad, within the action's [-pi/2, pi/2]) that turns an object held ``turn_rad``
    from the TCP onto ``slot``'s yaw (modulo its period), with the fingers along the slot's
    ``finger_yaw_rad`` (modulo a half turn, within an eighth turn) if it has one; of those the one
    nearest ``tcp_yaw_rad``: a held object slips in the fingers when the wrist turns far."""
    base = slot.yaw - turn_rad
    candidates = [base + m * slot.period_rad for m in range(-6, 7)]
    candidates = [y for y in candidates if -math.pi / 2 <= y <= math.pi / 2]
    if slot.finger_yaw_rad is not None:
        candidates = [y for y in candidates if abs(wrap_half_turn(y - slot.finger_yaw_rad)) <= math.pi / 4]
    return min(candidates, key=lambda y: abs(y - tcp_yaw_rad))


@dataclass
class PickPlaceExpert:
    """Plays every primitive of the env's task (``plan(env)`` after the reset, then ``action(step)``).

    ``schedule`` is in control steps of the env it runs in (pass the env's fps-scaled
    :class:`~lerobot_eam.envs.schedule.PickPlaceSchedule` for another rate). After a run,
    :attr:`picks` and :attr:`places` hold each primitive's labels, float32 [x, y, z, yaw].

    Example:
        >>> expert = PickPlaceExpert()
        >>> obs, info = env.reset(seed=0)
        >>> expert.plan(env.unwrapped)
        >>> action = expert.action(0)
    """

    schedule: PickPlaceSchedule = field(default_factory=PickPlaceSchedule)
    picks: list[np.ndarray] = field(default_factory=list)
    places: list[np.ndarray] = field(default_factory=list)
    _env: PickPlaceEnv | None = None

    def plan(self, env: PickPlaceEnv) -> np.ndarray:
        """Start an episode in ``env`` (just reset); returns the first pick."""
        self._env, self.picks, self.places = env, [], []
        return self._plan_pick(0)

    @property
    def num_primitives(self) -> int:
        if self._env is None:
            raise RuntimeError("call plan(env) after reset() first")
        return len(self._env.expert_order())

    @property
    def total_steps(self) -> int:
        """Steps of the whole episode: every primitive and the final hold."""
        return self.schedule.total_steps(self.num_primitives)

    def primitive_at(self, step: int) -> int:
        """The primitive (0-based) episode step ``step`` belongs to (the final hold: the last one)."""
        return min(step // self.schedule.primitive_steps, self.num_primitives - 1)

    def action(self, step: int) -> np.ndarray:
        """The action at episode step ``step``; plans a pick or a place when its primitive needs it
        (steps must come in order, as the env runs them)."""
        k = self.primitive_at(step)
        t = step - k * self.schedule.primitive_steps
        if k == len(self.picks):
            self._plan_pick(k)
        if t >= self.schedule.place_starts_at() and k == len(self.places):
            self.places.append(self._plan_place(k))
        elif t == self.schedule.lower_starts_at() and k < len(self.places):
            # Re-planned above the slot from how the object is held after the transport.
            self.places[k] = self._plan_place(k)
        return pick_place_action(self.schedule, t, self.picks[k], self.places[k] if k < len(self.places) else None)

    def _plan_pick(self, k: int) -> np.ndarray:
        env = self._env
        obj, _ = env.expert_order()[k]
        x, y, z, yaw = env.object_pose_now(obj)
        # The yaw nearest 0 among the object's symmetric ones keeps the wrist's turn short.
        pick_yaw = wrap_half_turn(_wrap_period(yaw, yaw_period_rad(env.object_half_size_m(obj))))
        self.picks.append(np.array([x, y, max(z, MIN_GRASP_HEIGHT_M), pick_yaw], dtype=np.float32))
        return self.picks[-1]

    def _plan_place(self, k: int) -> np.ndarray:
        env = self._env
        obj, slot_index = env.expert_order()[k]
        slot = env.slots()[slot_index]
        ox, oy, oz, oyaw = env.object_pose_now(obj)
        tx, ty, tz, tyaw, _ = (float(v) for v in env.tcp_state())
        # How the object is held, in the TCP's frame: offset (metres) and turn (radians).
        c, s = math.cos(tyaw), math.sin(tyaw)
        du, dv = c * (ox - tx) + s * (oy - ty), -s * (ox - tx) + c * (oy - ty)
        turn = oyaw - tyaw
        yaw = place_yaw(slot, turn, tyaw)
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = slot.xyz[0] - (c * du - s * dv), slot.xyz[1] - (s * du + c * dv)
        z = slot.xyz[2] - (oz - tz) + PLACE_DROP_M
        return np.array([x, y, z, yaw], dtype=np.float32)


def run_pick_place_episode(env: PickPlaceEnv, expert: PickPlaceExpert, seed: int, record=None) -> tuple[bool, dict, int]:
    """Roll out one expert episode; ``record(obs, action, info, primitive)`` is called per step before it runs.

    Returns (success, info, frames): the whole-task success at the last step (the result stood
    still until the end), the last step's info and the number of steps taken.
    """
    obs, info = env.reset(seed=seed)
    expert.plan(env)
    steps = expert.total_steps
    for t in range(steps):
        action = expert.action(t)
        if record is not None:
            record(obs, action, info, expert.primitive_at(t))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return bool(info["is_success"]), info, t + 1
