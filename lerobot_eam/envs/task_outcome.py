"""How a pick-and-place episode is judged (:class:`PickPlaceOutcome`): the picks, the places and the
whole task, from the objects' states at every step.

Poses are base frame: positions metres, yaws radians. A *slot* is where a task wants an object:
its centre (x, y, z above the table), its yaw and the object's yaw period (a cube looks the same
after a quarter turn, a rectangle after a half turn). The tolerances are those of
:mod:`lerobot_eam.envs.tasks`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from lerobot_eam.envs.metrics import yaw_error_deg
from lerobot_eam.envs.tasks import (
    LIFTED_NEAR_TCP_M,
    PLACE_TOLERANCE_M,
    PLACE_YAW_TOLERANCE_DEG,
    REST_SPEED_M_S,
    REST_TOLERANCE_M,
    STABLE_S,
    TCP_AWAY_M,
    UPRIGHT_MIN_COS,
)


@dataclass(frozen=True)
class ObjectState:
    """One task object now: centre ``xyz`` (m), ``yaw`` (rad), ``up_cos`` (its z axis' cosine with the
    vertical), ``speed_m_s`` (of its centre) and ``touched`` (a robot geom touches it)."""

    xyz: np.ndarray
    yaw: float
    up_cos: float
    speed_m_s: float
    touched: bool


@dataclass(frozen=True)
class Slot:
    """Where a task wants an object: centre ``xyz`` (m), ``yaw`` (rad), the object's yaw ``period_rad``,
    and ``finger_yaw_rad``, the TCP yaw (modulo a half turn) to place with, the fingers clear of the
    neighbours, or None where any will do."""

    xyz: np.ndarray
    yaw: float
    period_rad: float
    finger_yaw_rad: float | None = None


def in_slot(obj: ObjectState, slot: Slot) -> bool:
    """Whether ``obj`` rests in ``slot``: centre within :data:`PLACE_TOLERANCE_M` horizontally and
    :data:`REST_TOLERANCE_M` vertically, yaw within :data:`PLACE_YAW_TOLERANCE_DEG` modulo its
    period, upright, at rest and untouched by the robot."""
    return bool(
        math.hypot(*(obj.xyz[:2] - slot.xyz[:2])) <= PLACE_TOLERANCE_M
        and abs(obj.xyz[2] - slot.xyz[2]) <= REST_TOLERANCE_M
        and yaw_error_deg(obj.yaw, slot.yaw, slot.period_rad) <= PLACE_YAW_TOLERANCE_DEG
        and obj.up_cos >= UPRIGHT_MIN_COS
        and obj.speed_m_s <= REST_SPEED_M_S
        and not obj.touched
    )


def place_error(obj: ObjectState, slots: list[Slot]) -> tuple[float, float]:
    """How far ``obj`` rests from the slot nearest to it: the centres' horizontal distance (mm) and
    the yaw error (degrees, modulo the slot's period)."""
    dist_m = [math.hypot(*(obj.xyz[:2] - s.xyz[:2])) for s in slots]
    j = int(np.argmin(dist_m))
    return 1000.0 * dist_m[j], yaw_error_deg(obj.yaw, slots[j].yaw, slots[j].period_rad)


def held_yaw_deg(obj: ObjectState, tcp_yaw_rad: float, period_rad: float) -> float:
    """How ``obj`` sits in the fingers: its yaw minus the TCP's, degrees, modulo ``period_rad`` into
    [-period / 2, period / 2), rounded to 0.01."""
    d = (obj.yaw - tcp_yaw_rad + period_rad / 2) % period_rad - period_rad / 2
    return round(math.degrees(d), 2)


def held_offset_mm(obj: ObjectState, tcp_xyz: np.ndarray, tcp_yaw_rad: float) -> list[float]:
    """Where ``obj``'s centre sits from the TCP, horizontally, in the TCP's frame: [along its x, along
    its y] (mm, rounded to 0.01; the fingers close along y, so x is the offset they leave)."""
    dx, dy = float(obj.xyz[0] - tcp_xyz[0]), float(obj.xyz[1] - tcp_xyz[1])
    c, s = math.cos(tcp_yaw_rad), math.sin(tcp_yaw_rad)
    return [round(1000 * (c * dx + s * dy), 2), round(1000 * (-s * dx + c * dy), 2)]


def slots_filled(objects: list[ObjectState], slots: list[Slot], fillers: list[int]) -> int:
    """The most slots filled at once by distinct objects of ``fillers`` (indices into ``objects``),
    any object in any slot."""
    ok = [[in_slot(objects[i], s) for s in slots] for i in fillers]
    best = 0
    for perm in itertools.permutations(range(len(fillers)), len(slots)):
        best = max(best, sum(ok[p][j] for j, p in enumerate(perm)))
    return best


@dataclass
class PickPlaceOutcome:
    """What the env has judged of one pick-and-place episode (a fresh one at every reset).

    Attributes:
        num_slots: the task's slots (all filled is the goal).
        primitive: releases completed so far, i.e. the index of the primitive under way (a
            release: the gripper told to open after a close, and measured open).
        picks_lifted: closes during which an object was lifted >= ``lift_m`` above where it was at
            the close, within :data:`LIFTED_NEAR_TCP_M` of the TCP.
        places_ok: slots filled now (:func:`slots_filled`); ``max_places_ok`` the most so far.
        stable_steps: consecutive steps with every slot filled, the gripper told open and the TCP
            :data:`TCP_AWAY_M` from every object; ``is_success`` once they last :data:`STABLE_S`.
        ever_success: ``is_success`` held at some step.
        primitives: per primitive, ``lifted`` (its pick lifted an object), ``places_ok`` (the
            most slots filled between its release and the next close) and, once a lifted object is
            released, ``place_error_mm`` / ``place_yaw_error_deg``: :func:`place_error` of that
            object (the filler nearest the TCP at the release) at the last step before the next
            close or the episode's end, where it came to rest; ``held_yaw_at_lift_deg`` /
            ``held_yaw_at_release_deg``: how that object sat in the fingers, its yaw minus the TCP's
            (degrees, signed, modulo the first slot's period into [-period / 2, period / 2)) at the
            step the pick counted as lifted and at the release; ``held_offset_at_release_mm``, its
            centre from the TCP in the TCP's frame at the release (:func:`held_offset_mm`; a held
            cube moves along the TCP's x during the lift and transport, so only the release is
            recorded); ``pick_offset_at_close_mm``, the same offset of the object nearest the TCP
            at the primitive's (last) close, before the fingers move it: the pick's own error, so
            the release's x minus the close's is what the object slid in the fingers. The fingers
            do not square an object up, so a pick's yaw error stays in the hand and adds to the
            place's.
    """

    num_slots: int
    primitive: int = 0
    picks_lifted: int = 0
    places_ok: int = 0
    max_places_ok: int = 0
    stable_steps: int = 0
    is_success: bool = False
    ever_success: bool = False
    primitives: list[dict] = field(default_factory=lambda: [{"lifted": False, "places_ok": 0}])
    _closed: bool = False
    _z_at_close: list[float] = field(default_factory=list)
    _lifted_now: bool = False
    _armed: bool = False
    _judging: int | None = None
    _released_object: int | None = None

    def update(self, objects: list[ObjectState], slots: list[Slot], fillers: list[int], tcp_xyz: np.ndarray,
               tcp_yaw_rad: float, closed: bool, gripper_open: bool, lift_m: float, stable_steps_needed: int) -> bool:
        """One step's judgement of ``objects`` against the task's ``slots`` (filled by the objects
        ``fillers`` index): ``tcp_xyz`` / ``tcp_yaw_rad`` the TCP's pose now, ``closed`` the commanded
        gripper, ``gripper_open`` whether the fingers are measured open. Returns whether a release
        completed at this step (the env then re-renders the home view for the next primitive)."""
        filled = slots_filled(objects, slots, fillers)
        if closed and not self._closed:  # a close: a new pick
            self._z_at_close = [float(o.xyz[2]) for o in objects]
            self._lifted_now, self._armed, self._judging = False, True, None
            # The fingers have not moved the object yet: its offset from the TCP is the pick's own error.
            nearest = min(objects, key=lambda o: float(np.linalg.norm(o.xyz[:2] - tcp_xyz[:2])))
            self.primitives[self.primitive]["pick_offset_at_close_mm"] = held_offset_mm(nearest, tcp_xyz, tcp_yaw_rad)
        self._closed = closed
        if closed and not self._lifted_now:
            lifted = [i for i, (o, z0) in enumerate(zip(objects, self._z_at_close, strict=True))
                      if o.xyz[2] - z0 >= lift_m and np.linalg.norm(o.xyz - tcp_xyz) < LIFTED_NEAR_TCP_M]
            self._lifted_now = bool(lifted)
            if self._lifted_now:
                self.picks_lifted += 1
                rec = self.primitives[self.primitive]
                rec["lifted"] = True
                rec["held_yaw_at_lift_deg"] = held_yaw_deg(objects[lifted[0]], tcp_yaw_rad, slots[0].period_rad)
        self.places_ok = filled
        self.max_places_ok = max(self.max_places_ok, filled)
        if self._judging is not None:
            rec = self.primitives[self._judging]
            rec["places_ok"] = max(rec["places_ok"], filled)
            self._record_place_error(rec, objects, slots)
        away = not closed and all(np.linalg.norm(o.xyz - tcp_xyz) >= TCP_AWAY_M and not o.touched for o in objects)
        self.stable_steps = self.stable_steps + 1 if (filled == self.num_slots and away) else 0
        self.is_success = self.stable_steps >= stable_steps_needed
        self.ever_success = self.ever_success or self.is_success
        released = self._armed and not closed and gripper_open
        if released:
            self._armed, self._judging = False, self.primitive
            self.primitive += 1
            self.primitives.append({"lifted": False, "places_ok": 0})
            self.primitives[self._judging]["places_ok"] = filled
            carried = self.primitives[self._judging]["lifted"]
            self._released_object = (min(fillers, key=lambda i: float(np.linalg.norm(objects[i].xyz - tcp_xyz)))
                                     if carried else None)
            if carried:
                rec = self.primitives[self._judging]
                rec["held_yaw_at_release_deg"] = held_yaw_deg(objects[self._released_object], tcp_yaw_rad, slots[0].period_rad)
                rec["held_offset_at_release_mm"] = held_offset_mm(objects[self._released_object], tcp_xyz, tcp_yaw_rad)
            self._record_place_error(self.primitives[self._judging], objects, slots)
        return released

    def _record_place_error(self, rec: dict, objects: list[ObjectState], slots: list[Slot]) -> None:
        if self._released_object is None:  # the pick lifted nothing: nothing was placed
            return
        error_mm, yaw_deg = place_error(objects[self._released_object], slots)
        rec["place_error_mm"], rec["place_yaw_error_deg"] = round(error_mm, 2), round(yaw_deg, 2)

    def info(self) -> dict:
        """The task's keys of the env's ``info``."""
        return {
            "is_success": bool(self.is_success),
            "primitive": int(self.primitive),
            "picks_lifted": int(self.picks_lifted),
            "places_ok": int(self.places_ok),
        }

    def record(self) -> dict:
        """The task's fields of the episode log (lists per primitive: the last one may be unstarted)."""
        return {
            "is_success": bool(self.ever_success),
            "is_success_at_end": bool(self.is_success),
            "primitives_done": int(self.primitive),
            "picks_lifted": int(self.picks_lifted),
            "places_ok": int(self.places_ok),
            "max_places_ok": int(self.max_places_ok),
            "primitives": [dict(p) for p in self.primitives],
        }


def stable_steps_needed(fps: int) -> int:
    """Steps at ``fps`` Hz that make :data:`STABLE_S`."""
    return math.ceil(STABLE_S * fps - 1e-9)
