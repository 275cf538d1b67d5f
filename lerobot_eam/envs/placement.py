"""The per-episode draws of the scene at reset: the target's size and pose, the distractors' sizes,
colours and poses, and the arm's random start pose.

Every draw comes from the env's ``np_random`` in a fixed order, so a reset seed always gives the
same scene. Poses are base frame: (x, y) metres, yaw radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import mujoco
import numpy as np

from lerobot_eam.envs.configuration import RANDOM_HEIGHT, PandaGraspConfig
from lerobot_eam.envs.grasp_geometry import OBJECT_HEIGHT_RANGE_M
from lerobot_eam.envs.ik import TcpIK
from lerobot_eam.envs.scene import DISTRACTOR_PALETTE, PARK_QPOS
from lerobot_eam.workspace import Workspace

# Distractor sizes: half heights, box half sides and cylinder radii are drawn uniformly from this
# range, metres.
DISTRACTOR_HALF_HEIGHT_RANGE_M = (0.012, 0.03)
DISTRACTOR_BOX_HALF_SIDE_RANGE_M = (0.012, 0.035)
DISTRACTOR_RADIUS_RANGE_M = (0.012, 0.03)
# Smallest gap between the bounding circles of two placed objects, metres.
MIN_OBJECT_GAP_M = 0.015
PLACEMENT_TRIES = 500
# The random start pose (``start_pose="random"``): TCP height above the table and horizontal
# distance from the target's centre, metres. Low enough that the wrist image resolves the
# object, high enough for a straight approach that descends mostly vertically onto it.
START_HEIGHT_RANGE_M = (0.20, 0.30)
START_MAX_OFFSET_M = 0.10
START_IK_ITERATIONS = 60
START_MAX_TRIES = 200
# The largest IK position error of an accepted start pose, metres.
START_MAX_IK_ERROR_M = 2e-3


def footprint_half_extent(half_x: float, half_y: float, yaw: float) -> tuple[float, float]:
    """Half extents along base x and y of the bounding box of a box footprint with those half sides at that yaw."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return half_x * c + half_y * s, half_x * s + half_y * c


def sample_target_yaw(rng: np.random.Generator, rotation: str) -> float:
    """The target's yaw at reset for the config's ``rotation``: 0, pi/2, or uniform in [-pi/2, pi/2)."""
    if rotation == "none":
        return 0.0
    if rotation == "90":
        return math.pi / 2
    return float(rng.uniform(-math.pi / 2, math.pi / 2))


def sample_target_size(rng: np.random.Generator, cfg: PandaGraspConfig) -> np.ndarray:
    """Half extents (object x, y, z) of this episode's target, metres (see the config's
    ``object_height`` and ``size_jitter``); draws nothing for a fixed-size object."""
    hx, hy, hz = cfg.object_half_size_m
    if cfg.object_height == RANDOM_HEIGHT:
        hz = float(rng.uniform(*OBJECT_HEIGHT_RANGE_M)) / 2
    if cfg.size_jitter > 0:
        lo, hi = 1.0 - cfg.size_jitter, 1.0 + cfg.size_jitter
        # A cube keeps a square footprint: its quarter-turn grasp symmetry depends on it.
        kx, ky = (float(rng.uniform(lo, hi)),) * 2 if cfg.object == "cube" else rng.uniform(lo, hi, 2)
        hx, hy = hx * kx, hy * ky
    return np.array([hx, hy, hz], dtype=np.float64)


def sample_target_pose(rng: np.random.Generator, cfg: PandaGraspConfig, ws: Workspace, half_size_m) -> np.ndarray:
    """[x, y, yaw] of the target: its centre uniform in the config's region, the whole footprint
    inside the workspace."""
    hx, hy, _ = half_size_m
    yaw = sample_target_yaw(rng, cfg.rotation)
    ex, ey = footprint_half_extent(hx, hy, yaw)
    rx0, rx1, ry0, ry1 = cfg.region_box_m()
    lo_x, hi_x = max(rx0, ws.x_min_m + ex), min(rx1, ws.x_max_m - ex)
    lo_y, hi_y = max(ry0, ws.y_min_m + ey), min(ry1, ws.y_max_m - ey)
    if lo_x > hi_x or lo_y > hi_y:
        raise ValueError(
            f"region {cfg.region!r} is too small for a {cfg.object} that must lie fully inside the workspace"
        )
    return np.array([rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y), yaw])


def sample_distractors(rng: np.random.Generator, model: mujoco.MjModel, geoms: list[int], ws: Workspace,
                       target_pose: np.ndarray, target_half_size_m) -> list[tuple[float, float, float, float]]:
    """(x, y, yaw, half height) per distractor geom, none overlapping the target or each other; each
    one's size and colour are drawn and written to ``model`` (a box or a cylinder, as built)."""
    hx, hy, _ = target_half_size_m
    placed = [(target_pose[0], target_pose[1], math.hypot(hx, hy))]
    poses = []
    for i, g in enumerate(geoms):
        is_box = model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        half_h = float(rng.uniform(*DISTRACTOR_HALF_HEIGHT_RANGE_M))
        if is_box:
            half = rng.uniform(*DISTRACTOR_BOX_HALF_SIDE_RANGE_M, size=2)
            model.geom_size[g] = [half[0], half[1], half_h]
            radius = float(np.hypot(*half))
        else:
            r = float(rng.uniform(*DISTRACTOR_RADIUS_RANGE_M))
            model.geom_size[g] = [r, half_h, 0.0]
            radius = r
        # Keep the broad phase consistent with the new size.
        model.geom_rbound[g] = float(np.linalg.norm([radius, half_h]))
        model.geom_aabb[g, 3:] = [radius, radius, half_h]
        model.geom_rgba[g] = DISTRACTOR_PALETTE[int(rng.integers(len(DISTRACTOR_PALETTE)))]
        for _ in range(PLACEMENT_TRIES):
            x = float(rng.uniform(ws.x_min_m + radius, ws.x_max_m - radius))
            y = float(rng.uniform(ws.y_min_m + radius, ws.y_max_m - radius))
            if all(math.hypot(x - px, y - py) > radius + pr + MIN_OBJECT_GAP_M for px, py, pr in placed):
                break
        else:
            raise RuntimeError(f"could not place distractor {i} without overlap; use fewer distractors")
        yaw = float(rng.uniform(-math.pi, math.pi))
        placed.append((x, y, radius))
        poses.append((x, y, yaw, half_h))
    return poses


def sample_start_joints(rng: np.random.Generator, ik: TcpIK, ws: Workspace, target_pose: np.ndarray,
                        sees_target: Callable[[np.ndarray, float], bool]) -> np.ndarray:
    """The 7 arm joint angles of a random start pose, by rejection sampling: a TCP position above the
    target (height :data:`START_HEIGHT_RANGE_M`, within :data:`START_MAX_OFFSET_M` of its centre
    horizontally, clipped to the workspace) pointing straight down at yaw 0, kept when ``ik``
    (reset to the park pose for each try) reaches it within :data:`START_MAX_IK_ERROR_M` and
    ``sees_target(position, yaw)`` (the target's top face lies inside the wrist image)."""
    tx, ty, _ = target_pose
    for _ in range(START_MAX_TRIES):
        r = START_MAX_OFFSET_M * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, math.pi)
        pos = np.array([
            float(np.clip(tx + r * math.cos(a), ws.x_min_m, ws.x_max_m)),
            float(np.clip(ty + r * math.sin(a), ws.y_min_m, ws.y_max_m)),
            rng.uniform(*START_HEIGHT_RANGE_M),
        ])
        ik.reset(PARK_QPOS)
        q = ik.solve(pos, 0.0, iterations=START_IK_ITERATIONS)
        if ik.position_error_m(pos) < START_MAX_IK_ERROR_M and sees_target(pos, 0.0):
            return q
    raise RuntimeError(f"no random start pose sees the target at ({tx:.3f}, {ty:.3f}) m from the wrist camera")
