#!/usr/bin/env bash
# A check of the shipped training configs: generate a dataset of randomly rotated
# rectangles, train with `lerobot-train --config_path=configs/train_eam_<bb>.json` (only the
# dataset and output paths overridden) and score it with `lerobot-eval --env.rotation=random`.
# Prints one line per config: backbone, pc_success (lifted and held), median |yaw error| deg of
# the TCP at the close (env episode log), its median height error where the episode log has one,
# wall times.
#
#   bash benchmarks/train_config_rotated.sh OUT [BACKBONE ...]      # default: c8
#   env: LOCATIONS (20), EPISODES (100), SEED (0: dataset seed), EVAL_SEED (1000), and extra
#   arguments appended to the three commands: GEN_ARGS, TRAIN_ARGS, EVAL_ARGS. The height check
#   (random object heights, depth in and height out):
#   GEN_ARGS="--object-height random --depth-camera" TRAIN_ARGS="--policy.use_depth=true" \
#   EVAL_ARGS="--env.object_height=random --env.depth_camera=true" bash benchmarks/train_config_rotated.sh OUT c8
set -euo pipefail
out=$1; shift
backbones=("${@:-c8}")
locations=${LOCATIONS:-20} episodes=${EPISODES:-100}
root="$out/hub/eam/rrand$locations"
mkdir -p "$out"
if [ ! -f "$root/meta/eam_generation.json" ]; then
  python -m datasets_gen --repo-id "eam/rrand$locations" --root "$root" --num-locations "$locations" \
    --object rect --rotation random --region full --distractors 0 --seed "${SEED:-0}" --workers 2 ${GEN_ARGS:-} \
    > "$out/generate.log" 2>&1
fi
for bb in "${backbones[@]}"; do
  run="$out/train_$bb" ev="$out/eval_$bb"
  rm -rf "$run" "$ev"
  t0=$(date +%s)
  lerobot-train --config_path="configs/train_eam_$bb.json" --dataset.repo_id="eam/rrand$locations" \
    --dataset.root="$root" --output_dir="$run" --job_name="rrand_$bb" ${TRAIN_ARGS:-} > "$run.log" 2>&1
  t1=$(date +%s)
  lerobot-eval --policy.path="$run/checkpoints/last/pretrained_model" --env.type=eam_panda --env.object=rect \
    --env.rotation=random --env.live_camera=false --env.episode_log="$ev/episodes.jsonl" \
    --eval.n_episodes="$episodes" --eval.batch_size=2 --seed="${EVAL_SEED:-1000}" --policy.device=cpu \
    --output_dir="$ev" ${EVAL_ARGS:-} > "$ev.log" 2>&1
  t2=$(date +%s)
  python - "$bb" "$ev" "$((t1 - t0))" "$((t2 - t1))" <<'PY'
import json, statistics, sys
bb, ev, train_s, eval_s = sys.argv[1:]
pc = json.load(open(f"{ev}/eval_info.json"))["overall"]["pc_success"]
eps = [json.loads(line) for line in open(f"{ev}/episodes.jsonl") if json.loads(line).get("seed") is not None]
yaw = [e["yaw_error_deg"] for e in eps if e.get("yaw_error_deg") is not None]
med = f"{statistics.median(yaw):.1f}" if yaw else "n/a"
height = [e["height_error_mm"] for e in eps if e.get("height_error_mm") is not None and e["height_error_mm"] >= 0]
h = f", median height error {statistics.median(height):.1f} mm" if height else ""
print(f"{bb}: pc_success {pc:.1f} % ({len(eps)} episodes), median |yaw error| {med} deg{h}, train {train_s} s, eval {eval_s} s")
PY
done
