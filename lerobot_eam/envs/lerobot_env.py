"""LeRobot env type ``eam_panda``: ``lerobot-eval --env.type=eam_panda --env.object=rect ...``.

The fields are those of :class:`PandaGraspConfig` (inherited, one source of truth) plus LeRobot's
``EnvConfig`` fields; ``features`` / ``features_map`` follow the env's observation keys.

Depth to the policy (``--env.depth_camera=true``). LeRobot 0.6.1's ``preprocess_observation``
accepts only uint8 images under ``pixels`` (so the env keeps depth in ``obs["depth"]``) and drops
nested dicts it does not know, but it passes every other top-level array through as
``observation.<key>``, float32, the way env plugins are meant to add observations. So each env of
the vector env is wrapped by :class:`DepthObservation`, which moves ``obs["depth"][c]`` to ``obs[c]``,
and the env pre-processor (:meth:`EamPandaEnvConfig.get_env_processors`, run by ``lerobot-eval``
before the policy's) renames ``observation.<c>`` to the dataset's key ``image_key(c)`` and makes it
channel-first, (B, 1, H, W): the env's float32 heights above the table in metres, bit for bit, the
unit a depth policy trains on (``--dataset.depth_output_unit=m``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields

import gymnasium as gym
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.processor import ObservationProcessorStep, PolicyProcessorPipeline
from lerobot.utils.constants import ACTION, OBS_STATE, OBS_STR

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.features import TCP_DIM, image_key
from lerobot_eam.envs.tasks import TASK_GYM_NAMES
from lerobot_eam.errors import reported_by_cli

DEPTH_OBS_KEY = "depth"


class DepthObservation(gym.ObservationWrapper):
    """Moves the depth images ``obs["depth"][c]`` to the top level, ``obs[c]`` (float32 (H, W, 1), metres).

    LeRobot's ``preprocess_observation`` passes a top-level array through as ``observation.<c>``
    but drops the nested dict (module docstring).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        spaces = dict(env.observation_space.spaces)
        depth = spaces.pop(DEPTH_OBS_KEY)
        clash = sorted(set(depth.spaces) & set(spaces))
        if clash:
            raise ValueError(f"depth keys {clash} clash with the env's other observation keys")
        self.observation_space = gym.spaces.Dict({**spaces, **depth.spaces})

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        out.update(out.pop(DEPTH_OBS_KEY))
        return out


def make_depth_env(gym_id: str, disable_env_checker: bool, gym_kwargs: dict) -> gym.Env:
    """One env with its depth at the top level (:class:`DepthObservation`); module-level so it pickles."""
    return DepthObservation(gym.make(gym_id, disable_env_checker=disable_env_checker, **gym_kwargs))


@dataclass
class DepthImagesStep(ObservationProcessorStep):
    """Env pre-processor step: ``observation.<c>`` (B, H, W, 1) -> ``image_key(c)`` (B, 1, H, W), float32 metres."""

    cameras: list[str] = field(default_factory=list)

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        for camera in self.cameras:
            key = f"{OBS_STR}.{camera}"
            if key not in out:
                raise KeyError(
                    f"the env observation has no {key!r} (found {sorted(out)}): make the env with "
                    "EamPandaEnvConfig.create_envs, which wraps it in DepthObservation"
                )
            depth = torch.as_tensor(out.pop(key), dtype=torch.float32)
            if depth.ndim == 3:  # one env without the vector env's batch axis
                depth = depth.unsqueeze(0)
            out[image_key(camera)] = depth.permute(0, 3, 1, 2).contiguous()
        return out

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@EnvConfig.register_subclass("eam_panda")
@dataclass
class EamPandaEnvConfig(EnvConfig, PandaGraspConfig):
    """LeRobot config of ``lerobot_eam/PandaGrasp-v0`` (see :class:`PandaGraspConfig` for fields).

    Example:
        lerobot-eval --policy.path=outputs/eam/checkpoints/last/pretrained_model \\
            --env.type=eam_panda --env.object=rect --env.rotation=random --env.distractors=3
    """

    # LeRobot's own field is the env's task (``--env.task=grasp|stack|place|pyramid``); the gym id
    # saved configs hold, "PandaGrasp-v0", still means grasp. ``__post_init__`` makes it the name.
    task: str | None = TASK_GYM_NAMES["grasp"]
    # EnvConfig declares fps = 30 and, as the first base, its default would win over
    # PandaGraspConfig's: restate the env's own.
    fps: int = PandaGraspConfig.fps
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        with reported_by_cli("env"):  # the message, not draccus' "Couldn't instantiate", ends the CLI output
            PandaGraspConfig.__post_init__(self)
        n = self.image_size
        cams = self.camera_names
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(TCP_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(TCP_DIM,)),
            **{f"pixels/{c}": PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3)) for c in cams},
            **{c: PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 1)) for c in self.depth_camera_names},
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{c}": image_key(c) for c in cams},
            **{c: image_key(c) for c in self.depth_camera_names},
        }

    @property
    def package_name(self) -> str:
        return "lerobot_eam"

    @property
    def gym_id(self) -> str:
        return f"lerobot_eam/{TASK_GYM_NAMES[self.task]}"

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """LeRobot's vector env; with ``depth_camera`` each env is a :class:`DepthObservation`."""
        if not self.depth_camera:
            return super().create_envs(n_envs, use_async_envs)
        from gymnasium.vector import AutoresetMode

        asynchronous = use_async_envs and n_envs > 1
        vec_cls = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
        make_one = functools.partial(make_depth_env, self.gym_id, self.disable_env_checker, self.gym_kwargs)
        extra = {"context": "forkserver"} if asynchronous else {}  # as LeRobot's EnvConfig.create_envs
        vec = vec_cls([make_one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **extra)
        return {self.type: {0: vec}}

    def get_env_processors(self) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
        """(pre, post) env processors of ``lerobot-eval``: the depth images to ``observation.images.*``."""
        steps = [DepthImagesStep(cameras=self.depth_camera_names)] if self.depth_camera else []
        return PolicyProcessorPipeline(steps=steps), PolicyProcessorPipeline(steps=[])

    def grasp_config(self) -> PandaGraspConfig:
        """The plain env config (without LeRobot's fields)."""
        return PandaGraspConfig(**{f.name: getattr(self, f.name) for f in fields(PandaGraspConfig)})

    @property
    def gym_kwargs(self) -> dict:
        # A plain dict pickles cleanly into AsyncVectorEnv workers.
        return {
            "config": self.grasp_config().to_dict(),
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_steps,
        }
