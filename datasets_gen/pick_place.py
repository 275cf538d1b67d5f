"""Recording one pick-and-place demonstration (``--task stack|place|pyramid``) for :mod:`datasets_gen.serial`.

Per frame, beside the grasp datasets' features: ``primitive_index`` (0, 1, 2 within the episode),
``grasp_target`` and ``place_target`` (the frame's primitive's pick and place, TCP [x, y, z, yaw],
base frame, m, rad: where the gripper closes and where it opens), and ``top_home`` (and
``top_home_depth``) as the env rendered it at the start of the frame's primitive, constant within
it (the env re-renders it at each release, so the frames of a primitive's retreat would otherwise
show the next primitive's view).
"""

from __future__ import annotations

import numpy as np

from datasets_gen.config import GenerationConfig, GenerationError, derive_seed
from lerobot_eam.envs.features import (
    GRASP_TARGET_KEY,
    HOME_CAMERA,
    HOME_DEPTH_CAMERA,
    PLACE_TARGET_KEY,
    PRIMITIVE_INDEX_KEY,
    image_key,
)
from lerobot_eam.envs.pick_place import PickPlaceEnv
from lerobot_eam.envs.schedule import PickPlaceSchedule
from lerobot_eam.pick_place_expert import PickPlaceExpert, run_pick_place_episode

HOME_KEYS = (image_key(HOME_CAMERA), image_key(HOME_DEPTH_CAMERA))


def _rounded(v) -> list[float]:
    return [round(float(x), 6) for x in v]


def record_pick_place(env: PickPlaceEnv, cfg: GenerationConfig, loc: int, grasp_idx: int, record: dict,
                      max_attempts: int) -> tuple[list[dict], dict]:
    """Frames and record entry of one successful expert episode for location ``loc``.

    The expert is deterministic given the scene, so a failed attempt (dropped, counted in
    ``record["failed_attempts"]``) is retried on a new scene: attempt 0 uses the location's seed,
    attempt ``a`` the seed derived from (seed, location, grasp, a).
    """
    schedule = PickPlaceSchedule().scaled_to_fps(cfg.env.fps)
    for attempt in range(max_attempts):
        env_seed = derive_seed(cfg.seed, loc) if attempt == 0 else derive_seed(cfg.seed, loc, grasp_idx, attempt)
        expert = PickPlaceExpert(schedule=schedule)
        frames: list[dict] = []
        homes: dict[int, dict] = {}

        def keep(obs, action, info, primitive, _frames=frames, _homes=homes):
            frame = {image_key(k): v for k, v in {**obs["pixels"], **obs.get("depth", {})}.items()}
            home = {k: frame[k] for k in HOME_KEYS if k in frame}
            frame.update(_homes.setdefault(primitive, home))
            frame["observation.state"] = obs["agent_pos"].astype(np.float32)
            frame["action"] = action.astype(np.float32)
            frame[PRIMITIVE_INDEX_KEY] = np.array([primitive], dtype=np.int64)
            frame["task"] = env.task
            _frames.append(frame)

        success, _, _ = run_pick_place_episode(env, expert, seed=env_seed, record=keep)
        if not success:
            record["failed_attempts"] += 1
            continue
        for frame in frames:
            k = int(frame[PRIMITIVE_INDEX_KEY][0])
            frame[GRASP_TARGET_KEY] = expert.picks[k].astype(np.float32)
            frame[PLACE_TARGET_KEY] = expert.places[k].astype(np.float32)
        return frames, {
            "location": loc,
            "grasp": grasp_idx,
            "attempt": attempt,
            "env_seed": env_seed,
            "target_pose": _rounded(env.target_pose),
            "goal_pose": _rounded(env.unwrapped._goal_pose),
            GRASP_TARGET_KEY: _rounded(expert.picks[0]),
            PLACE_TARGET_KEY: _rounded(expert.places[0]),
            "primitives": [{GRASP_TARGET_KEY: _rounded(p), PLACE_TARGET_KEY: _rounded(q)}
                           for p, q in zip(expert.picks, expert.places, strict=True)],
        }
    raise GenerationError(
        f"the pick-and-place expert failed {max_attempts} times at location {loc} (task {cfg.env.task}); "
        "check --region (the task's objects must fit apart in it)"
    )
