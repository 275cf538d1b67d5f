"""Thesis chapter 8 experiments on LeRobot: ``python -m lerobot_eam.experiments run|report|list``.

One JSON config per experiment in ``configs/experiments/`` (schema: :mod:`.config`). ``run``
generates the datasets (:func:`datasets_gen.generate.generate`, seeded per replicate), trains each
cell's replicates with the ``lerobot-train`` CLI and evaluates their final checkpoints with the
``lerobot-eval`` CLI (subprocesses, as :mod:`lerobot_eam.pipeline` does), one evaluation per test
condition, then writes ``results/<experiment>/`` (per-run JSONs, ``table.md``, plots,
``results_section.md``). ``report`` re-aggregates the run JSONs without running anything.

Modules: :mod:`.config` (dataclasses, strict parsing), :mod:`.runner` (plan, caches, subprocesses,
process pool), :mod:`.analysis` (map equivariance, map grids, latency), :mod:`.report` (statistics,
tables, plots, RESULTS.md section).
"""

from lerobot_eam.experiments.config import ConfigError, ExperimentConfig, load_config, parse_config

CONFIG_DIR_NAME = "configs/experiments"

__all__ = ["CONFIG_DIR_NAME", "ConfigError", "ExperimentConfig", "load_config", "parse_config"]
