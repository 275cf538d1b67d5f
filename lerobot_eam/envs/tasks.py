"""The env's tasks: ``grasp`` (the default, one pick and lift) and the pick-and-place tasks.

A *primitive* is one pick and one place; ``stack`` and ``place`` have one, ``pyramid`` three.
``--env.task`` (LeRobot's ``EnvConfig.task``) takes a task name; the gym id a saved config holds,
``PandaGrasp-v0``, still means ``grasp``.
"""

from __future__ import annotations

GRASP_TASK = "grasp"
TASKS = (GRASP_TASK, "stack", "place", "pyramid")
# Picks-and-places per episode of each pick-and-place task.
PRIMITIVES = {"stack": 1, "place": 1, "pyramid": 3}
