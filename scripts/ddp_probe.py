"""`lerobot-train` with a record of what each data-parallel process trains on.

Launch it exactly like `lerobot-train` (same arguments), e.g. on CPU:

    EAM_PROBE_DIR=outputs/probe OMP_NUM_THREADS=1 accelerate launch --multi_gpu --num_processes 2 \
        --main_process_port 0 scripts/ddp_probe.py --policy.type=eam --dataset.repo_id=... ...

Every call of ``EAMPolicy.forward`` appends one JSON line to ``$EAM_PROBE_DIR/rank<R>.jsonl``: the
dataset frame indices of that process' batch, the grasp labels (x, y in the base frame, m) the loss
was computed against, the metrics ``forward`` returned for that shard, the process group's backend
and world size, and the sum of the parameters the step computed with. ``summarise``
(``python scripts/ddp_probe.py --summarise DIR``) reports the steps where two ranks shared a frame
or had unequal weights, and how many distinct frames the ranks saw together. The training itself is
LeRobot's, unchanged: only ``forward`` is wrapped, and it returns what EAM's ``forward`` returned.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path


def _install_recorder(out_dir: Path) -> None:
    import torch.distributed as dist

    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

    rank = int(os.environ.get("RANK", "0"))
    out_dir.mkdir(parents=True, exist_ok=True)
    log = (out_dir / f"rank{rank}.jsonl").open("w")
    forward = EAMPolicy.forward

    def recording_forward(self, batch):
        loss, info = forward(self, batch)
        label = batch[self.config.label_key][..., :2]
        record = {
            "rank": rank,
            "index": batch["index"].tolist(),
            "label_xy_m": label.reshape(len(batch["index"]), -1, 2)[:, 0].tolist(),
            "backend": dist.get_backend() if dist.is_initialized() else None,
            "world_size": dist.get_world_size() if dist.is_initialized() else 1,
            # DDP keeps the replicas equal: the same sum on every rank at every step
            "param_sum": float(sum(p.detach().double().sum() for p in self.parameters())),
            **info,
        }
        log.write(json.dumps(record) + "\n")
        log.flush()
        return loss, info

    EAMPolicy.forward = recording_forward


def summarise(probe_dir: Path) -> dict:
    """Per-rank records -> {'steps', 'world_size', 'backend', 'overlapping_steps', 'frames_seen', ...}."""
    ranks = {}
    for path in sorted(probe_dir.glob("rank*.jsonl")):
        records = [json.loads(line) for line in path.read_text().splitlines()]
        ranks[records[0]["rank"]] = records
    steps = min(len(r) for r in ranks.values())
    overlapping = [s for s in range(steps) if len(set().union(*(set(ranks[k][s]["index"]) for k in ranks)))
                   < sum(len(ranks[k][s]["index"]) for k in ranks)]
    desynced = [s for s in range(steps) if len({ranks[k][s]["param_sum"] for k in ranks}) > 1]
    frames = sorted(set().union(*(set(i) for r in ranks.values() for rec in r[:steps] for i in [rec["index"]])))
    return {
        "world_size": {k: r[0]["world_size"] for k, r in ranks.items()},
        "backend": {k: r[0]["backend"] for k, r in ranks.items()},
        "steps": steps,
        "overlapping_steps": overlapping,
        "steps_with_unequal_weights": desynced,
        "frames_seen": len(frames),
        "per_step_index": {k: [rec["index"] for rec in r[:steps]] for k, r in ranks.items()},
        "per_step_decode_error_mm": {k: [rec["decode_error_mm"] for rec in r[:steps]] for k, r in ranks.items()},
    }


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--summarise":
        print(json.dumps(summarise(Path(sys.argv[2])), indent=1))
        return
    from lerobot.scripts.lerobot_train import main as lerobot_train_main
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # imports lerobot_eam, as lerobot-train itself does
    _install_recorder(Path(os.environ["EAM_PROBE_DIR"]))
    lerobot_train_main()


if __name__ == "__main__":
    main()
