"""EAM's action head for pick-and-place: the pick / place switch on the gripper state.

Actions are the env's absolute 5-D TCP targets [x, y, z, yaw, gripper] (base frame, m, rad, gripper
0 open .. 1 closed). A *primitive* is one pick and one place, played with the scripted expert's own
:class:`~lerobot_eam.envs.schedule.PickPlaceSchedule` through
:func:`~lerobot_eam.envs.schedule.pick_place_action` (approach, descend, close, lift; transport at
a safe height, lower, set down, open, retreat), so the policy moves exactly as the demonstrations.

:class:`PickPlaceActor` switches between pick and place per batch element with the thesis' binary
switch (9.2: "whether the gripper fingers are closed"), read from ``observation.state``'s gripper at
the two decision steps of a primitive:

* its first step (after a reset, and after the previous primitive's retreat): holding an object
  (:meth:`PickPlaceActor.holding`) goes straight to the place, with the object where the TCP holds
  it as the pick; otherwise a pick is decoded from the current top image, which the env re-renders
  for each primitive, so every primitive re-plans from the scene the last one left;
* the first transport step (after the lift): holding, the place map conditioned on the pick just
  made is decoded; not holding (a missed pick), the primitive restarts with a new pick.

After ``primitives`` primitives (the task's count, read from the training dataset) the gripper
stays open above the result while the env judges it; with ``primitives`` None it goes on re-planning.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from lerobot_eam.envs.features import TCP_DIM
from lerobot_eam.envs.schedule import PickPlaceSchedule, pick_place_action

GRIPPER_INDEX = TCP_DIM - 1  # observation.state's gripper field (lerobot_eam.envs.features.TCP_FIELDS)


class PickPlaceActor:
    """Per-element pick / place state of one batch of episodes (module docstring).

    Args:
        pick: ``(batch, rows) -> (n, 4)`` picks [x, y, z, yaw] decoded from the batch's rows ``rows``.
        place: ``(batch, rows, picks (n, 4)) -> (n, 4)`` places [x, y, z, yaw] conditioned on the picks.
        schedule: the primitive's schedule at the env's rate.
        holding_range: (min, max) gripper state (0 open .. 1 closed) read as "holds an object": the
            fingers have closed at least ``min`` of their travel but are stopped short of ``max``
            (closed on nothing they read ~1).
        primitives: primitives per episode, or None (no end).
    """

    def __init__(self, pick: Callable, place: Callable, schedule: PickPlaceSchedule, holding_range: tuple[float, float],
                 primitives: int | None = None) -> None:
        self._pick, self._place = pick, place
        self.schedule = schedule
        self.holding_range = holding_range
        self.primitives = primitives
        self.batch_size: int | None = None

    def holding(self, gripper: Tensor) -> Tensor:
        """(B,) bool: the gripper state (0 open .. 1 closed) says the fingers hold an object."""
        lo, hi = self.holding_range
        return (gripper >= lo) & (gripper <= hi)

    def _start(self, n: int) -> None:
        self.batch_size = n
        self.step = torch.zeros(n, dtype=torch.long)  # step within the primitive
        self.pending = torch.ones(n, dtype=torch.bool)  # the gripper state decides at this step
        self.done = torch.zeros(n, dtype=torch.long)  # primitives finished
        self.pick = torch.zeros(n, 4, dtype=torch.float32)  # the primitive's pick, base frame, m, rad
        self.place = torch.full((n, 4), float("nan"))  # its place once decoded

    @property
    def in_place(self) -> Tensor:
        """(B,) bool: the element plays the place part of its primitive."""
        return self.step >= self.schedule.place_starts_at()

    def next_action(self, batch: dict[str, Tensor], state: Tensor, advance: bool = True) -> Tensor:
        """(B, 5) actions for ``batch`` (whose TCP state is ``state`` (B, 5)); ``advance`` moves the schedules on."""
        n = state.shape[0]
        if self.batch_size is None:
            self._start(n)
        elif n != self.batch_size:
            raise ValueError(
                f"select_action got a batch of {n} observations, but this episode's pick-and-place state is for "
                f"{self.batch_size}: call policy.reset() at the start of every episode"
            )
        if self.pending.any():
            self._decide(batch, state, self.holding(state[:, GRIPPER_INDEX].float().cpu()))
        out = []
        for i in range(n):
            place = None if torch.isnan(self.place[i]).any() else self.place[i].numpy()
            out.append(pick_place_action(self.schedule, int(self.step[i]), self.pick[i].numpy(), place))
        if advance:
            self._advance()
        return torch.from_numpy(np.stack(out)).to(state.device)

    def _advance(self) -> None:
        s = self.schedule
        finished = self._all_done()
        self.step = torch.where(finished, self.step, self.step + 1)
        ended = (self.step >= s.primitive_steps) & ~finished
        self.done = self.done + ended.long()
        over = self._all_done()
        # Past the last primitive the step stays at the end: pick_place_action holds the retreat pose.
        self.step = torch.where(ended & ~over, torch.zeros_like(self.step), self.step)
        self.pending = (ended & ~over) | (self.step == s.place_starts_at())

    def _all_done(self) -> Tensor:
        if self.primitives is None:
            return torch.zeros_like(self.pending)
        return self.done >= self.primitives

    def _decide(self, batch: dict[str, Tensor], state: Tensor, holds: Tensor) -> None:
        at_start = self.pending & (self.step == 0)
        to_pick = self.pending & ~holds  # at the start, or a missed pick after the lift: a (new) pick
        to_place = self.pending & holds
        self.pending[:] = False
        if to_pick.any():
            rows = to_pick.nonzero().flatten()
            self.pick[rows] = self._pick(batch, rows).float().cpu()
            self.place[rows] = float("nan")
            self.step[rows] = 0
        if to_place.any():
            rows = to_place.nonzero().flatten()
            # An element that starts a primitive holding an object made no pick: it is where the TCP holds it.
            tcp = state[rows.to(state.device), :4].float().cpu()
            self.pick[rows] = torch.where(at_start[rows][:, None], tcp, self.pick[rows])
            self.place[rows] = self._place(batch, rows, self.pick[rows]).float().cpu()
            self.step[rows] = self.schedule.place_starts_at()
