"""lerobot-eam: Spatially Equivariant Action Maps for LeRobot.

Importing the package registers the gym id ``lerobot_eam/PandaGrasp-v0``, the LeRobot env type
``eam_panda`` and the policy type ``eam`` (LeRobot's plugin discovery imports it through the
``lerobot_policy_eam`` distribution).
"""

import os

# Headless rendering; must be set before mujoco is first imported anywhere in the process.
os.environ.setdefault("MUJOCO_GL", "egl")

from gymnasium.envs.registration import register, registry  # noqa: E402

GYM_ID = "lerobot_eam/PandaGrasp-v0"

if GYM_ID not in registry:
    register(id=GYM_ID, entry_point="lerobot_eam.envs.panda_grasp:PandaGraspEnv", max_episode_steps=45)

from lerobot_eam.envs import lerobot_env  # noqa: E402,F401  (registers env type `eam_panda`)
from lerobot_eam.policies.eam import configuration_eam  # noqa: E402,F401  (registers policy type `eam`)

__version__ = "0.1.0"
