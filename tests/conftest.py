"""Shared test fixtures and settings.

Tests marked ``@pytest.mark.slow`` (registered in pyproject.toml) start a CLI or a training,
generate a dataset or roll out many env episodes; ``bash scripts/test.sh --quick`` (``pytest -m
"not slow"``) leaves them out for fast iteration, ``bash scripts/test.sh`` and CI run them all.
Expensive inputs (datasets, checkpoints, experiment runs) are module- or session-scoped
fixtures built once and shared by the tests that read them.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # `-n auto` starts one worker a core: torch's default of one thread a core in every worker
    # (and in the CLIs they start) would oversubscribe the cores. Set before numpy / torch load.
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


def red_mask(image: np.ndarray) -> np.ndarray:
    """Pixels showing the (red) target object."""
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return (r > 120) & (g < 90) & (b < 90) & (r - g > 60)


@pytest.fixture(scope="session")
def cube_env():
    from lerobot_eam.envs.configuration import PandaGraspConfig
    from lerobot_eam.envs.panda_grasp import PandaGraspEnv

    env = PandaGraspEnv(PandaGraspConfig(object="cube"))
    yield env
    env.close()


@pytest.fixture(autouse=True)
def _package_logs_reach_caplog():
    """CLIs run in-process (``main()``) point the package logger at their terminal and stop its
    propagation; restore it so later tests' ``caplog`` sees the package's records."""
    import logging

    yield
    package = logging.getLogger("lerobot_eam")
    package.propagate = True
    for handler in list(package.handlers):
        package.removeHandler(handler)
