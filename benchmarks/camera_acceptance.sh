#!/usr/bin/env bash
# The perspective camera through the policy, from the README's and docs/camera.md's commands:
# C8 (configs/train_eam_c8.json) after 20 demonstrations of randomly rotated rectangles seen by the
# default perspective camera (tilted 34 deg, off-centre) against the orthographic camera, the same
# 20 placements and the same 50 test seeds; the camera then moved by 3 cm and 3 deg, evaluated with
# a new calibration and with the stale one; and the same placements recorded in joint space
# (--record joints) and labelled by forward kinematics (datasets_gen label); and RGB-D with random
# object heights and sizes through the perspective camera (--policy.use_depth=true).
#   bash benchmarks/camera_acceptance.sh WORKDIR      (~20 min on 2 cores; results in WORKDIR/eval/*/episodes.jsonl)
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
source "$REPO/scripts/_venv.sh"
mkdir -p "$1" && cd "$1"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
C8="--config_path=$REPO/configs/train_eam_c8.json"
EVAL=(--env.type=eam_panda --env.object=rect --env.rotation=random --env.live_camera=false --eval.n_episodes=50
      --eval.batch_size=2 --policy.device=cpu)
MOVED=(--env.camera=perspective --env.camera_tilt_deg=37 --env.camera_x_m=1.03)
python -m lerobot_eam.calibrate --render --env.camera=perspective --out calibration.json
python -m lerobot_eam.calibrate --render "${MOVED[@]}" --out moved.json
GEN=(--num-locations 20 --object rect --rotation random --no-progress)
python -m datasets_gen --repo-id me/persp20 --root hub/me/persp20 "${GEN[@]}" --no-live-camera --camera perspective &
python -m datasets_gen --repo-id me/ortho20 --root hub/me/ortho20 "${GEN[@]}" --no-live-camera
wait
python -m datasets_gen --repo-id me/teleop20 --root hub/me/teleop20 "${GEN[@]}" --camera perspective --record joints
python -m datasets_gen --repo-id me/persp_h20 --root hub/me/persp_h20 "${GEN[@]}" --no-live-camera --camera perspective \
    --object-height random --size-jitter 0.3 --depth-camera
python -m datasets_gen label --root hub/me/teleop20 --out hub/me/teleop20_labelled --calibration calibration.json --no-progress
lerobot-train "$C8" --policy.calibration=calibration.json --dataset.repo_id=me/persp20 --dataset.root=hub/me/persp20 \
    --output_dir=train/persp20_c8 > train_persp.log 2>&1 &
lerobot-train "$C8" --dataset.repo_id=me/ortho20 --dataset.root=hub/me/ortho20 --output_dir=train/ortho20_c8 > train_ortho.log 2>&1
wait
lerobot-train "$C8" --dataset.repo_id=me/teleop20_labelled --dataset.root=hub/me/teleop20_labelled \
    --output_dir=train/teleop20_c8 > train_teleop.log 2>&1
lerobot-train "$C8" --policy.use_depth=true --policy.calibration=calibration.json --dataset.repo_id=me/persp_h20 \
    --dataset.root=hub/me/persp_h20 --dataset.depth_output_unit=m --output_dir=train/persp_h20_c8 > train_depth.log 2>&1
ev() {  # name, checkpoint, extra flags
  local name=$1 ckpt=$2; shift 2
  lerobot-eval --policy.path="train/$ckpt/checkpoints/last/pretrained_model" "${EVAL[@]}" "$@" \
      --env.episode_log="eval/$name/episodes.jsonl" --output_dir="eval/$name" > "eval_$name.log" 2>&1
}
ev persp persp20_c8 --env.camera=perspective & ev ortho ortho20_c8; wait
ev moved_recal persp20_c8 "${MOVED[@]}" --policy.calibration=moved.json & ev moved_stale persp20_c8 "${MOVED[@]}"; wait
ev teleop teleop20_c8 --env.camera=perspective --policy.calibration=calibration.json &
ev persp_depth persp_h20_c8 --env.camera=perspective --env.object_height=random --env.size_jitter=0.3 --env.depth_camera=true; wait
python - <<'PY'
import json, math, statistics
for name in ("ortho", "persp", "moved_recal", "moved_stale", "teleop", "persp_depth"):
    rs = [json.loads(line) for line in open(f"eval/{name}/episodes.jsonl")]
    rs = [r for r in rs if r.get("seed") is not None]
    err = [1000 * math.dist(r["tcp_xy_at_close"], r["target_pose"][:2]) for r in rs if r.get("tcp_xy_at_close")]
    print(f"{name}: {len(rs)} episodes, lift {100 * sum(r['is_success'] for r in rs) / len(rs):.0f} %, "
          f"reached {100 * sum(r['is_reached'] for r in rs) / len(rs):.0f} %, grasp error {statistics.median(err):.1f} mm, "
          f"height error {statistics.median(r['height_error_mm'] for r in rs):.2f} mm")
PY
