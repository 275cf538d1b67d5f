"""Thesis chapter 8 experiments on LeRobot: ``python -m lerobot_eam.experiments run|report|publish|list``.

One JSON config per experiment in ``configs/experiments/``. ``run`` generates the datasets
(:func:`datasets_gen.generate.generate`, seeded per replicate), trains each cell's replicates with
the ``lerobot-train`` CLI and evaluates their final checkpoints with the ``lerobot-eval`` CLI (both
through :mod:`lerobot_eam.lerobot_cli`), one evaluation per test condition, then writes
``results/<experiment>/`` (per-run JSONs, ``table.md``, plots, ``results_section.md``). ``report``
re-aggregates the run JSONs without running anything.

Modules, each importing only those before it:

- :mod:`.specs` (the parts of a config), :mod:`.config` (:class:`ExperimentConfig`, the schema),
  :mod:`.parsing` (strict JSON -> dataclasses);
- :mod:`.store` (digests, atomic JSON, locks, machine info), :mod:`.curves` (training-loss
  curves from ``lerobot-train``'s log), :mod:`.plan` (runs, their paths, seeds and cache keys);
- :mod:`.analysis` (map equivariance, map grids, latency), :mod:`.stages` (datasets, training,
  evaluation: cached), :mod:`.tables` and :mod:`.plots` (statistics, table, figures),
  :mod:`.report` (``table.md``, ``results_section.md``, RESULTS.md), :mod:`.runner` (one run, the
  process pool, the whole experiment).
"""

from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.parsing import load_config, parse_config
from lerobot_eam.experiments.specs import ConfigError

__all__ = ["ConfigError", "ExperimentConfig", "load_config", "parse_config"]
