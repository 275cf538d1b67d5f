"""The README's main job: ``python -m lerobot_eam.pipeline`` (``bash scripts/main.sh``).

A preset of the experiment runner (:mod:`lerobot_eam.experiments`): one dataset of
``--num-locations`` demonstrations (``--object``, ``--rotation``: randomly rotated by default, no
distractors, whole workspace; only the reset-time ``top_home`` view is recorded, all EAM reads),
one EAM policy per backbone trained with ``lerobot-train`` (``--steps`` of ``--batch-size``, seed 1000,
the recipe of ``configs/train_eam_*.json``), each evaluated with ``lerobot-eval`` on
``--eval-episodes`` episodes (seeds 1000, 1001, ...: positions and yaws not in the dataset); the
policies predict the grasp yaw (EAM's ``predict_yaw``, the default); the backbones
run side by side, one process each. Writes ``<out>/report.md`` (table, dataset preview, overlays,
wall times) beside the runner's outputs (``runs/``, ``datasets/``, ``train/``, ``eval/``,
``table.md``). Finished stages are skipped on a re-run. The dataset is also linked at
``<out>/hub/eam/<object>_<N>``, the root the README's ``lerobot-train`` commands and
``configs/train_eam_*.json`` read.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from lerobot_eam.envs.configuration import ROTATIONS, PandaGraspConfig
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.plan import ExperimentPaths
from lerobot_eam.experiments.runner import run_experiment
from lerobot_eam.experiments.specs import DatasetSpec, ModelSpec, TestSpec
from lerobot_eam.experiments.store import link_dataset, machine_info, machine_kind, read_json
from lerobot_eam.lerobot_cli import log_package_to
from lerobot_eam.viz import dataset_preview


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m lerobot_eam.pipeline", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/main", help="output directory (report.md, runs/, datasets/, train/, eval/)")
    ap.add_argument("--num-locations", type=int, default=75)
    ap.add_argument("--object", default="rect", choices=["cube", "rect"])
    ap.add_argument("--rotation", default="random", choices=list(ROTATIONS), help="object yaw at reset, training and evaluation")
    ap.add_argument("--backbones", nargs="+", default=["unet", "C8"])
    ap.add_argument("--steps", type=int, default=300, help="training steps per backbone")
    # Batch 8: the 75 images are seen ~32 times each in 300 steps, enough for both backbones to lift
    # every test rectangle, at half the compute of batch 16 (RESULTS.md, "Main job").
    ap.add_argument("--batch-size", type=int, default=8, help="training batch size")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="dataset seed")
    args = ap.parse_args(argv)
    log_package_to(sys.stderr)
    out = Path(args.out).resolve()
    name = f"{args.object}{args.num_locations}"
    cfg = ExperimentConfig(
        name="main", title="lerobot-eam main job", thesis_section="", description=__doc__.split("\n\n")[1],
        datasets=[DatasetSpec(name=name, num_locations=args.num_locations, seed=args.seed,
                              env=PandaGraspConfig(object=args.object, rotation=args.rotation, live_camera=False))],
        models=[ModelSpec(name=bb, label=f"EAM {bb}", policy="eam", args={"backbone": bb}, steps=args.steps,
                          batch_size=args.batch_size, num_workers=0) for bb in args.backbones],
        tests=[TestSpec(name="eval")], replicates=1, eval_episodes=args.eval_episodes,
    )
    command = shlex.join(["python", "-m", "lerobot_eam.pipeline", *argv])
    # The backbones train and evaluate side by side (cores // backbones torch threads each).
    jobs = max(1, min(len(args.backbones), os.cpu_count() or 1))
    summary = run_experiment(cfg, ExperimentPaths(out=out, exp_dir=out, shared=out), jobs=jobs, command=command)
    if summary.failed:
        print("\n".join(f"error: {run_id}: {error}" for run_id, error in summary.failed.items()), file=sys.stderr)
        return 1
    runs = [read_json(out / "runs" / f"{name}__{bb}__r0.json") for bb in args.backbones]
    ds = runs[0]["dataset"]
    link = out / "hub" / "eam" / f"{args.object}_{args.num_locations}"
    link_dataset(link, ds["root"])
    preview = dataset_preview(ds["root"], ds["repo_id"], out / "preview.png")
    m, seeds = machine_info(), runs[0]["tests"]["eval"]["seeds"]
    fmt = lambda v, digits=0: "n/a" if v is None else f"{v:.{digits}f}"  # noqa: E731
    lines = [
        "# lerobot-eam main job", "",
        f"Machine: {machine_kind(m)}, CPU only. "
        f"Command: `bash scripts/main.sh` (`{command}`).", "",
        f"- dataset `{link.relative_to(out)}`: {ds['episodes']} episodes of {args.object}s (rotation {args.rotation}), "
        f"{ds['failed_attempts']} failed expert attempts dropped, generated in {fmt(ds['generation_s'])} s",
        f"- training: `lerobot-train`, {args.steps} steps of batch {args.batch_size} per backbone; evaluation: `lerobot-eval`, "
        f"{args.eval_episodes} episodes (seeds {seeds[0]}..{seeds[1]}, positions not in the dataset)", "",
        "| backbone | is_success (lift) | is_reached (TCP in grasp region, yaw within tolerance) | median yaw error deg "
        "| lerobot pc_success | train s | eval s |", "|---|---|---|---|---|---|---|",
    ]
    for bb, run in zip(args.backbones, runs, strict=True):
        ev = run["tests"]["eval"]
        lines.append(f"| {bb} | {ev['is_success_pct']:.0f}% ({ev['n']} ep) | {ev['is_reached_pct']:.0f}% | "
                     f"{fmt(ev.get('median_yaw_error_deg'), 1)} | {ev['pc_success_lerobot']:.0f}% | "
                     f"{fmt(run['model']['train_s'])} | {fmt(ev['eval_s'])} |")
    table = lines[-len(runs) - 2:]
    lines += ["", f"Wall time of this run: {summary.wall_s:.0f} s.", "", f"![dataset preview]({preview.relative_to(out)})", ""]
    for bb, run in zip(args.backbones, runs, strict=True):
        lines += [f"Overlays, {bb} (input, action map (max over grasp angles), decoded gripper / true object):", ""]
        lines += [f"![{bb} {i}]({Path(p).relative_to(out)})" for i, p in enumerate(run["tests"]["eval"]["overlays"])]
        lines.append("")
    (out / "report.md").write_text("\n".join(lines))
    print("\n".join(table))
    print(f"[pipeline] wrote {out / 'report.md'} ({summary.wall_s:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
