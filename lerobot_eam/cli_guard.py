"""Clear last lines for two path mistakes in ``lerobot-train`` / ``lerobot-eval``.

- ``--dataset.root`` naming a directory without ``meta/info.json``: LeRobot falls back to the
  Hub, and the command ends, ~200 lines later, in an unrelated ``OfflineModeIsEnabled`` (or a Hub
  404), the real ``FileNotFoundError`` far above it. :func:`check_dataset_root` raises one error
  naming the directory, ``--dataset.root`` and ``--dataset.repo_id``.
- ``--policy.path`` naming a training output directory rather than its checkpoint: LeRobot says
  ``config.json not found``; :func:`check_policy_path` names the checkpoint that is there.

Both checks run only where LeRobot itself would fail, so a working command is unchanged.
:func:`install` (run when this module is imported, which the package does, i.e. LeRobot's plugin discovery)
wraps ``lerobot.datasets.factory.make_dataset`` (what ``make_train_eval_datasets`` calls; the
factory is imported by ``lerobot-train`` before it imports plugins, and is wrapped only once it is
loaded, so importing this package stays light) and ``PreTrainedConfig.from_pretrained`` (which
``lerobot-eval`` calls while it parses its flags: the error is a draccus ``DecodingError``, which
LeRobot prints as ``error: <message>``).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

from lerobot_eam.errors import DatasetRootError, PolicyPathError

INFO_FILE = "meta/info.json"
CONFIG_FILE = "config.json"
# Where a pretrained_model directory sits below what users pass instead: a training output
# directory, its checkpoints directory, one checkpoint.
CHECKPOINT_DIRS = ("checkpoints/last/pretrained_model", "last/pretrained_model", "pretrained_model")


def check_dataset_root(root: str | Path | None, repo_id: str | None) -> None:
    """Raise :class:`DatasetRootError` when ``root`` is given and holds no ``meta/info.json``."""
    if root is None or (Path(root) / INFO_FILE).is_file():
        return
    root = Path(root)
    if not root.exists():
        state = "does not exist"
    elif not root.is_dir():
        state = "is a file"
    else:
        state = f"holds no {INFO_FILE}"
    nested = [p.parent.parent for p in sorted(root.glob(f"*/*/{INFO_FILE}")) + sorted(root.glob(f"*/{INFO_FILE}"))]
    hint = f" (a dataset is at {nested[0]}: pass --dataset.root={nested[0]})" if root.is_dir() and nested else ""
    raise DatasetRootError(
        f"--dataset.root={root} {state}, so it is not a LeRobot dataset{hint}: pass --dataset.root=<the directory "
        f"holding {INFO_FILE}> (e.g. the --root of `python -m datasets_gen`) with its --dataset.repo_id (now "
        f"{repo_id!r}), or leave --dataset.root out to load --dataset.repo_id from $HF_LEROBOT_HOME or the Hub"
    )


def check_policy_path(path: str | Path) -> None:
    """Raise :class:`PolicyPathError` when ``path`` is a local directory without ``config.json``."""
    path = Path(path)
    if not path.is_dir() or (path / CONFIG_FILE).is_file():
        return
    found = [path / sub for sub in CHECKPOINT_DIRS if (path / sub / CONFIG_FILE).is_file()]
    found = found or [path / sub for sub in CHECKPOINT_DIRS if (path / sub).is_dir()]
    if found:
        fix = f"it looks like a training output: pass --policy.path={found[0]}"
    else:
        fix = "pass the pretrained_model directory of a checkpoint (<output_dir>/checkpoints/last/pretrained_model)"
    raise PolicyPathError(f"--policy.path={path} holds no {CONFIG_FILE}: {fix}")


def _wrap_make_dataset(factory) -> None:
    original = factory.make_dataset
    if getattr(original, "_eam_checked", False):
        return

    @functools.wraps(original)
    def make_dataset(cfg, *args, **kwargs):
        check_dataset_root(cfg.dataset.root, cfg.dataset.repo_id)
        return original(cfg, *args, **kwargs)

    make_dataset._eam_checked = True
    factory.make_dataset = make_dataset
    package = sys.modules.get("lerobot.datasets")
    if package is not None and getattr(package, "make_dataset", None) is original:
        package.make_dataset = make_dataset


def _wrap_from_pretrained(config_cls) -> None:
    original = config_cls.__dict__["from_pretrained"].__func__
    if getattr(original, "_eam_checked", False):
        return

    @functools.wraps(original)
    def from_pretrained(cls, pretrained_name_or_path, *args, **kwargs):
        check_policy_path(pretrained_name_or_path)
        return original(cls, pretrained_name_or_path, *args, **kwargs)

    from_pretrained._eam_checked = True
    config_cls.from_pretrained = classmethod(from_pretrained)


def install() -> None:
    """Wrap LeRobot's dataset factory (if loaded) and policy-config loader with the checks above; idempotent."""
    from lerobot.configs.policies import PreTrainedConfig

    _wrap_from_pretrained(PreTrainedConfig)
    factory = sys.modules.get("lerobot.datasets.factory")
    if factory is not None:
        _wrap_make_dataset(factory)


install()

__all__ = ["check_dataset_root", "check_policy_path", "install"]
