"""The env's tasks: ``grasp`` (the default, one pick and lift) and the pick-and-place tasks.

A *primitive* is one pick and one place; ``stack`` and ``place`` have one, ``pyramid`` three.
``--env.task`` (LeRobot's ``EnvConfig.task``) takes a task name; the gym id a saved config holds,
``PandaGrasp-v0``, still means ``grasp``. This module is the home of what a task *is*: its
objects, its goal geometry and the tolerances its success is judged with
(:mod:`lerobot_eam.envs.task_outcome` judges, :mod:`lerobot_eam.envs.pick_place` simulates).

Tasks (every object's yaw follows the config's ``rotation``; positions are drawn in its ``region``):

- ``stack``: the red cube and a blue cube; the red one must end on top of the blue one, aligned
  (yaw modulo a quarter turn).
- ``place``: the red rectangle and a flat green outline (a visual patch without collision: it
  cannot be grasped and has no height); the rectangle must end inside it at its yaw (modulo a
  half turn).
- ``pyramid``: the red, blue and yellow cubes and a flat green base marker; two cubes side by side
  on the marker's two base slots, the third on top across both (3 picks, 3 places). The expert
  places red, blue, yellow in that order; success accepts any assignment of cubes to slots.
"""

from __future__ import annotations

import math

GRASP_TASK = "grasp"
TASKS = (GRASP_TASK, "stack", "place", "pyramid")
# Picks-and-places per episode of each pick-and-place task.
PRIMITIVES = {"stack": 1, "place": 1, "pyramid": 3}
# The gym id (below ``lerobot_eam/``) each task is registered under; the grasp one is also what a
# saved LeRobot env config holds in ``task``.
TASK_GYM_NAMES = {GRASP_TASK: "PandaGrasp-v0", "stack": "PandaStack-v0", "place": "PandaPlace-v0",
                  "pyramid": "PandaPyramid-v0"}
# The red target object a pick-and-place task moves first, and the movable 4 cm cubes beside it.
TASK_OBJECTS = {"stack": "cube", "place": "rect", "pyramid": "cube"}
TASK_BLOCKS = {"stack": 1, "place": 0, "pyramid": 2}
# Episode steps of a pick-and-place task: this many times ``episode_length`` per primitive (at the
# default 45 steps, 135 per primitive: the expert's primitive takes 91 steps at 10 Hz, its final
# hold 8, and the whole-task success needs 5 steps at rest).
STEPS_PER_PRIMITIVE_FACTOR = 3

# Goal geometry. The place outline is the rectangle's footprint grown by this margin on every side,
# metres: visible around a placed rectangle, and within the centre tolerance.
PATCH_MARGIN_M = 0.008
# Thickness of the flat outline / marker (visual only), metres.
PATCH_THICKNESS_M = 0.001
# Gap between the pyramid's two base cubes, metres: they never touch, and the top cube (4 cm) still
# rests 1.7 cm on each.
PYRAMID_GAP_M = 0.006

# Success tolerances (docs/env.md, "Pick-and-place tasks", justifies them).
PLACE_TOLERANCE_M = 0.015
PLACE_YAW_TOLERANCE_DEG = 10.0
REST_TOLERANCE_M = 0.005  # |z - the slot's resting z|: on its support, not held above or sunk
UPRIGHT_MIN_COS = math.cos(math.radians(10.0))  # the object's z axis within 10 deg of vertical
REST_SPEED_M_S = 0.02  # slower than this counts as at rest
STABLE_S = 0.5  # how long the whole goal must hold, with the gripper open and away
TCP_AWAY_M = 0.05  # the TCP at least this far from every task object's centre
LIFTED_NEAR_TCP_M = 0.05  # a lifted object closer than this to the TCP counts as picked


def canonical_task(task: str | None) -> str:
    """The task name of ``task``: a name of :data:`TASKS`, or a gym id of :data:`TASK_GYM_NAMES` (with
    or without the ``lerobot_eam/`` prefix); None means ``grasp``."""
    if task is None:
        return GRASP_TASK
    name = task.removeprefix("lerobot_eam/")
    by_gym = {gym: t for t, gym in TASK_GYM_NAMES.items()}
    return by_gym.get(name, name)


def is_pick_place(task: str) -> bool:
    """Whether ``task`` (a canonical name) is a pick-and-place task."""
    return task in PRIMITIVES


def task_object(task: str, obj: str) -> str:
    """The object a config with ``task`` and ``object`` moves: the task's own (the rectangle for
    ``place``, which the default ``cube`` stands for) or, for ``grasp``, ``obj``."""
    return TASK_OBJECTS.get(task, obj) if obj == "cube" else obj


def validate_task(cfg) -> None:
    """Refuse a :class:`~lerobot_eam.envs.configuration.PandaGraspConfig` whose task cannot run with
    its other fields; every message starts with the field's name and says the fix."""
    if cfg.task not in TASKS:
        raise ValueError(f"task must be one of {TASKS} (or the gym id {TASK_GYM_NAMES[GRASP_TASK]!r}), got {cfg.task!r}")
    if not is_pick_place(cfg.task):
        return
    if cfg.object != TASK_OBJECTS[cfg.task]:
        raise ValueError(f"object must be {TASK_OBJECTS[cfg.task]!r} for task={cfg.task} (the task's red object), "
                         f"got {cfg.object!r}: leave object at its default")
    for name, default in (("distractors", 0), ("object_height", None), ("size_jitter", 0.0), ("start_pose", "home")):
        if getattr(cfg, name) != default:
            raise ValueError(f"{name} must stay at its default {default!r} for task={cfg.task} (a pick-and-place "
                             f"scene holds only the task's objects, at their nominal sizes, from the parked arm), "
                             f"got {getattr(cfg, name)!r}")


def episode_steps(task: str, episode_length: int) -> int:
    """Steps before truncation: ``episode_length`` for ``grasp``, :data:`STEPS_PER_PRIMITIVE_FACTOR`
    times it per primitive for a pick-and-place task."""
    return episode_length * STEPS_PER_PRIMITIVE_FACTOR * PRIMITIVES[task] if is_pick_place(task) else episode_length


def goal_patch_half_m(task: str, object_half_m, block_half_m) -> tuple[float, float] | None:
    """Half extents (local x, y) of the task's flat goal patch, metres, or None (no patch): the
    rectangle's outline for ``place``, the two base slots' marker for ``pyramid``."""
    if task == "place":
        return object_half_m[0] + PATCH_MARGIN_M, object_half_m[1] + PATCH_MARGIN_M
    if task == "pyramid":
        return block_half_m[0] + PATCH_MARGIN_M, 2 * block_half_m[1] + PYRAMID_GAP_M / 2 + PATCH_MARGIN_M
    return None


def pyramid_slots_local(block_half_m) -> list[tuple[float, float, float]]:
    """The pyramid's three slots in the marker's frame: (x, y, z of the cube's centre), metres, z
    above the table: the two base slots along the marker's local y, then the top one across them."""
    hx, hy, hz = block_half_m
    s = hy + PYRAMID_GAP_M / 2
    return [(0.0, -s, hz), (0.0, s, hz), (0.0, 0.0, 3 * hz)]
