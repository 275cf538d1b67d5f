"""LeRobot env type ``eam_panda``: ``lerobot-eval --env.type=eam_panda --env.object=rect ...``.

The fields are those of :class:`PandaGraspConfig` (inherited, one source of truth) plus LeRobot's
``EnvConfig`` fields; ``features`` / ``features_map`` follow the env's observation keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_eam.envs.configuration import PandaGraspConfig, image_key
from lerobot_eam.errors import reported_by_cli


@EnvConfig.register_subclass("eam_panda")
@dataclass
class EamPandaEnvConfig(EnvConfig, PandaGraspConfig):
    """LeRobot config of ``lerobot_eam/PandaGrasp-v0`` (see :class:`PandaGraspConfig` for fields).

    Example:
        lerobot-eval --policy.path=outputs/eam/checkpoints/last/pretrained_model \\
            --env.type=eam_panda --env.object=rect --env.rotation=random --env.distractors=3
    """

    task: str | None = "PandaGrasp-v0"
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
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(5,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(5,)),
            **{f"pixels/{c}": PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3)) for c in cams},
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{c}": image_key(c) for c in cams},
        }

    @property
    def package_name(self) -> str:
        return "lerobot_eam"

    @property
    def gym_id(self) -> str:
        return f"lerobot_eam/{self.task}"

    def grasp_config(self) -> PandaGraspConfig:
        """The plain env config (without LeRobot's fields)."""
        return PandaGraspConfig(**{f.name: getattr(self, f.name) for f in fields(PandaGraspConfig)})

    @property
    def gym_kwargs(self) -> dict:
        # A plain dict pickles cleanly into AsyncVectorEnv workers.
        return {
            "config": self.grasp_config().to_dict(),
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
        }
