"""The README's main job: ``python -m lerobot_eam.pipeline``.

Generates a 75-location dataset of vertical rectangles, trains the ``unet`` and ``C8`` EAM
policies with ``lerobot-train`` (configs/train_eam_*.json), evaluates each with ``lerobot-eval``
on 100 episodes, and writes ``<out>/report.md`` with a table and overlay images. Every stage is
skipped when its output already exists, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from datasets_gen.generate import GenerationConfig, GenerationError, generate
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.viz import dataset_preview, save_map_overlay

REPO_ROOT = Path(__file__).resolve().parents[1]
EVAL_SEED = 1000  # lerobot-eval's default seed: episode i uses seed EVAL_SEED + i


def lerobot_bin(name: str) -> str:
    """Path of a console script (``lerobot-train``...) of the running interpreter's venv."""
    candidate = Path(sys.executable).parent / name
    return str(candidate) if candidate.exists() else name


def run_logged(cmd: list[str], log_path: Path, desc: str) -> float:
    """Run a LeRobot command, its output to a log file; returns wall seconds. Raises with the log tail."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    print(f"[pipeline] {desc}: {' '.join(cmd)}\n[pipeline]   log: {log_path}", flush=True)
    t0 = time.time()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO_ROOT)
        _follow_progress(proc, log_path, desc)
    if proc.returncode != 0:
        tail = log_path.read_text()[-3000:]
        raise RuntimeError(f"{desc} failed (exit {proc.returncode}); last lines of {log_path}:\n{tail}")
    return time.time() - t0


def _follow_progress(proc: subprocess.Popen, log_path: Path, desc: str) -> None:
    """A progress bar fed by the tqdm counters LeRobot writes to the log."""
    import re

    from tqdm import tqdm

    # LeRobot's outer bars only ("Training", "Stepping through eval batches"), not the per-rollout ones.
    pattern = re.compile(rb"(?:Training|Stepping through eval batches): +\d+%\|[^|]*\| *(\d+)/(\d+)")
    bar = None
    while proc.poll() is None:
        time.sleep(1.0)
        data = log_path.read_bytes()[-65536:]
        hits = pattern.findall(data)
        if hits:
            done, total = (int(v) for v in hits[-1])
            if bar is None or bar.total != total:
                if bar is not None:
                    bar.close()
                bar = tqdm(total=total, desc=f"  {desc}", leave=False)
            bar.n = done
            bar.refresh()
    if bar is not None:
        bar.close()


def seeded_episodes(log_path: Path) -> list[dict]:
    """Episode records of lerobot-eval's episodes (auto-reset leftovers have no seed)."""
    if not log_path.exists():
        return []
    recs = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    return sorted((r for r in recs if r["seed"] is not None), key=lambda r: r["seed"])


def compose_overlays(eval_dir: Path, episodes: list[dict], workspace, count: int = 4, start_seed: int = EVAL_SEED) -> list[Path]:
    """Redraw the policy's first overlays with the true object centre from the env log.

    Overlay ``i`` is the ``i``-th decode of the eval, i.e. the episode with seed ``start_seed + i``
    (the ``--seed`` lerobot-eval ran with).
    """
    by_seed = {r["seed"]: r for r in episodes}
    out = []
    for i in range(count):
        npz = eval_dir / "overlays" / f"overlay_{i:04d}.npz"
        rec = by_seed.get(start_seed + i)
        if not npz.exists() or rec is None:
            break
        d = np.load(npz)
        tx, ty, _ = rec["target_pose"]
        path = eval_dir / f"report_overlay_{i}.png"
        verdict = "lifted" if rec["is_success"] else ("reached" if rec["is_reached"] else "missed")
        save_map_overlay(
            path, d["image"].astype(np.float32), d["map"], workspace, decoded_xy=tuple(d["decoded_xy"]),
            true_xy=(tx, ty), title=f"episode {i}: {verdict}",
        )
        out.append(path)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lerobot_eam.pipeline", description=__doc__)
    ap.add_argument("--out", default="outputs/main", help="output directory (hub/, train/, eval/, report.md)")
    ap.add_argument("--num-locations", type=int, default=75)
    ap.add_argument("--object", default="rect", choices=["cube", "rect"])
    ap.add_argument("--backbones", nargs="+", default=["unet", "C8"])
    ap.add_argument("--steps", type=int, default=400, help="training steps per backbone (batch 16)")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="dataset seed")
    args = ap.parse_args(argv)

    out = Path(args.out).resolve()
    t_start = time.time()
    repo_id = f"eam/{args.object}_{args.num_locations}"
    root = out / "hub" / repo_id
    env_cfg = PandaGraspConfig(object=args.object)
    cfg = GenerationConfig(repo_id=repo_id, root=str(root), num_locations=args.num_locations, seed=args.seed, env=env_cfg)
    t0 = time.time()
    print(f"[pipeline] demonstrations: {cfg.num_episodes} -> {root}", flush=True)
    # resume=True completes a partial dataset, returns a complete one as is, and refuses one that
    # was generated with other parameters (e.g. by an older version of the env).
    try:
        record = generate(cfg, resume=root.exists())
    except GenerationError as e:
        print(f"error: {e}\n(delete {root} or pass another --out)", file=sys.stderr)
        return 2
    gen_s = time.time() - t0
    preview = dataset_preview(root, repo_id, out / "preview.png")

    rows = []
    overlays: dict[str, list[Path]] = {}
    for bb in args.backbones:
        tag = bb.lower()
        train_dir = out / "train" / f"eam_{tag}"
        ckpt = train_dir / "checkpoints" / "last" / "pretrained_model"
        config_path = REPO_ROOT / "configs" / f"train_eam_{tag}.json"
        train_s = None
        if not (ckpt / "model.safetensors").exists():
            if train_dir.exists():
                import shutil

                shutil.rmtree(train_dir)  # an unfinished run: lerobot-train refuses an existing dir
            cmd = [lerobot_bin("lerobot-train")]
            cmd += [f"--config_path={config_path}"] if config_path.exists() else ["--policy.type=eam", f"--policy.backbone={bb}"]
            cmd += [
                f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", f"--output_dir={train_dir}",
                f"--steps={args.steps}", f"--save_freq={args.steps}", "--policy.push_to_hub=false", "--wandb.enable=false",
                "--policy.device=cpu", f"--job_name=eam_{tag}",
            ]
            train_s = run_logged(cmd, out / "logs" / f"train_{tag}.log", f"train {bb}")
        eval_dir = out / "eval" / f"eam_{tag}"
        info_path = eval_dir / "eval_info.json"
        eval_s = None
        if not info_path.exists():
            if eval_dir.exists():
                import shutil

                shutil.rmtree(eval_dir)
            cmd = [
                lerobot_bin("lerobot-eval"), f"--policy.path={ckpt}", "--env.type=eam_panda", f"--env.object={args.object}",
                f"--eval.n_episodes={args.eval_episodes}", "--eval.batch_size=2", f"--output_dir={eval_dir}",
                f"--env.episode_log={eval_dir / 'episodes.jsonl'}", f"--policy.overlay_dir={eval_dir / 'overlays'}",
                f"--seed={EVAL_SEED}",
            ]
            eval_s = run_logged(cmd, out / "logs" / f"eval_{tag}.log", f"eval {bb}")
        info = json.loads(info_path.read_text())
        summary_path = eval_dir / "summary.json"
        if summary_path.exists():  # stages skipped on this run: keep the times measured when they ran
            previous = json.loads(summary_path.read_text())
            train_s = train_s if train_s is not None else previous.get("train_s")
            eval_s = eval_s if eval_s is not None else previous.get("eval_s")
        episodes = seeded_episodes(eval_dir / "episodes.jsonl")
        n = len(episodes)
        reached = sum(r["is_reached"] for r in episodes)
        lifted = sum(r["is_success"] for r in episodes)
        rows.append({
            "backbone": bb,
            "pc_success_lerobot": info["overall"]["pc_success"],
            "n": n,
            "is_success_pct": 100.0 * lifted / max(n, 1),
            "is_reached_pct": 100.0 * reached / max(n, 1),
            "train_s": train_s,
            "eval_s": eval_s,
        })
        overlays[bb] = compose_overlays(eval_dir, episodes, env_cfg.workspace)
        summary_path.write_text(json.dumps(rows[-1], indent=1))

    total_s = time.time() - t_start
    lines = [
        "# lerobot-eam main job",
        "",
        f"Machine: {platform.node()} ({platform.machine()}, {os.cpu_count()} cores, CPU only). "
        f"Command: `bash scripts/main.sh` (`python -m lerobot_eam.pipeline --out {args.out}`).",
        "",
        f"- dataset `{repo_id}`: {len(record['episodes'])} episodes of {args.object}s, "
        f"{record['failed_attempts']} failed expert attempts dropped"
        + (f", generated in {gen_s:.0f} s" if gen_s > 1 else " (reused)"),
        f"- training: `lerobot-train`, {args.steps} steps of batch 16 per backbone; evaluation: `lerobot-eval`, "
        f"{args.eval_episodes} episodes (seeds {EVAL_SEED}..{EVAL_SEED + args.eval_episodes - 1}, positions not in the dataset)",
        "",
        "| backbone | is_success (lift) | is_reached (thesis metric) | lerobot pc_success | train s | eval s |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        fmt = lambda v: "n/a" if v is None else f"{v:.0f}"  # noqa: E731
        lines.append(
            f"| {r['backbone']} | {r['is_success_pct']:.0f}% ({r['n']} ep) | {r['is_reached_pct']:.0f}% | "
            f"{r['pc_success_lerobot']:.0f}% | {fmt(r['train_s'])} | {fmt(r['eval_s'])} |"
        )
    lines += ["", f"Wall time of this run: {total_s:.0f} s.", "", f"![dataset preview]({preview.relative_to(out)})", ""]
    for bb, paths in overlays.items():
        lines.append(f"Overlays, {bb} (input, action map, decoded x / true o):")
        lines.append("")
        lines += [f"![{bb} {i}]({p.relative_to(out)})" for i, p in enumerate(paths)]
        lines.append("")
    report = out / "report.md"
    report.write_text("\n".join(lines))
    print("\n".join(lines[8 : 10 + len(rows)]))
    print(f"[pipeline] wrote {report} ({total_s:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
