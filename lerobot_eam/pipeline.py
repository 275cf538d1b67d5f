"""The README's main job: ``python -m lerobot_eam.pipeline`` (generate demos, preview them).

Issue B extends it with training and evaluation; every step is skipped when its output exists.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from datasets_gen.generate import GenerationConfig, generate, read_generation_record
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.viz import dataset_preview


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lerobot_eam.pipeline", description=__doc__)
    ap.add_argument("--out", default="outputs/main", help="output directory (datasets, previews, report)")
    ap.add_argument("--num-locations", type=int, default=75)
    ap.add_argument("--object", default="rect", choices=["cube", "rect"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    out = Path(args.out)
    t0 = time.time()
    repo_id = f"eam/{args.object}_{args.num_locations}"
    root = out / "hub" / repo_id
    cfg = GenerationConfig(
        repo_id=repo_id, root=str(root), num_locations=args.num_locations, seed=args.seed, env=PandaGraspConfig(object=args.object)
    )
    record = read_generation_record(root) if root.exists() else None
    if record is None or len(record["episodes"]) < cfg.num_episodes:
        print(f"[pipeline] generating {cfg.num_episodes} demonstrations -> {root}")
        record = generate(cfg, resume=root.exists())
    else:
        print(f"[pipeline] dataset {root} complete ({len(record['episodes'])} episodes), reusing it")
    preview = dataset_preview(root, repo_id, out / "preview.png")
    report = out / "report.md"
    report.write_text(
        "\n".join(
            [
                "# lerobot-eam main job",
                "",
                f"- dataset: `{repo_id}` at `{root}`: {len(record['episodes'])} episodes, "
                f"{record['failed_attempts']} failed expert attempts dropped",
                f"- preview: ![preview]({preview.name})",
                f"- wall time of this run: {time.time() - t0:.0f} s",
                "",
            ]
        )
    )
    print(f"[pipeline] wrote {report} and {preview}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
