"""lerobot-eam: Spatially Equivariant Action Maps for LeRobot.

Importing the package registers the gym ids ``lerobot_eam/PandaGrasp-v0`` (and the pick-and-place
tasks' ``PandaStack-v0``, ``PandaPlace-v0``, ``PandaPyramid-v0``), the LeRobot env type
``eam_panda`` and the policy types ``eam`` and ``cnn_lstm`` (the velocity baseline) (LeRobot's plugin discovery imports it through the
``lerobot_policy_eam`` distribution).
"""

import logging
import os

# Headless rendering; must be set before mujoco is first imported anywhere in the process.
os.environ.setdefault("MUJOCO_GL", "egl")


class _TorchcodecFallbackFilter(logging.Filter):
    """Shortens LeRobot's torchcodec fallback warning (~80 lines of FFmpeg load tracebacks) to one line.

    Where torchcodec is installed without loadable FFmpeg libraries, LeRobot logs every load attempt
    with its traceback each time it picks a default video backend, then decodes with pyav, which
    works. Those tracebacks made every log look like a crash; real errors are unaffected. The
    line is logged once per process.
    """

    shown = False

    def filter(self, record: logging.LogRecord) -> bool:
        if "'torchcodec' is installed but cannot be loaded" in str(record.msg):
            if self.shown:
                return False
            self.shown = True
            record.msg = (
                "torchcodec cannot be loaded (no usable FFmpeg shared libraries): LeRobot decodes "
                "videos with pyav. `python -c 'import torchcodec'` shows why."
            )
            record.args = ()
            record.levelno, record.levelname = logging.INFO, "INFO"
        return True


logging.getLogger("lerobot.utils.import_utils").addFilter(_TorchcodecFallbackFilter())

from gymnasium.envs.registration import register, registry  # noqa: E402

from lerobot_eam.envs.configuration import PandaGraspConfig  # noqa: E402
from lerobot_eam.envs.tasks import TASK_GYM_NAMES, is_pick_place  # noqa: E402

GYM_ID = f"lerobot_eam/{TASK_GYM_NAMES['grasp']}"

if GYM_ID not in registry:
    register(id=GYM_ID, entry_point="lerobot_eam.envs.panda_grasp:PandaGraspEnv", max_episode_steps=PandaGraspConfig().episode_length)
# The pick-and-place tasks (lerobot_eam.envs.tasks): the same env type, their own gym ids.
for _task, _name in TASK_GYM_NAMES.items():
    if is_pick_place(_task) and f"lerobot_eam/{_name}" not in registry:
        register(id=f"lerobot_eam/{_name}", entry_point="lerobot_eam.envs.pick_place:PickPlaceEnv",
                 kwargs={"task": _task}, max_episode_steps=PandaGraspConfig(task=_task).episode_steps)

from lerobot_eam import cli_guard  # noqa: E402,F401  (clear last lines for --dataset.root / --policy.path mistakes)
from lerobot_eam.envs import lerobot_env  # noqa: E402,F401  (registers env type `eam_panda`)
from lerobot_eam.policies.cnn_lstm import configuration_cnn_lstm  # noqa: E402,F401  (registers policy type `cnn_lstm`)
from lerobot_eam.policies.eam import configuration_eam  # noqa: E402,F401  (registers policy type `eam`)

__version__ = "0.1.0"
