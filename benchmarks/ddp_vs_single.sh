#!/usr/bin/env bash
# Same effective batch, same seed, same number of optimizer updates: N data-parallel processes
# (accelerate launch --multi_gpu on CPU, gloo) at batch B/N against one process at batch B, each
# scored by lerobot-eval. Prints one line per run: backbone, processes, wall time of training,
# pc_success.
#
#   bash benchmarks/ddp_vs_single.sh DATASET_ROOT REPO_ID OUT [BACKBONE ...]
#   env: STEPS (400), BATCH (16, the effective batch), NPROC (2), EPISODES (50), OBJECT (rect),
#        RUNS ("1 $NPROC": the process counts to run, in order),
#        SINGLE_THREADS (OMP threads of the single process; default nproc, the same cores as the
#        N processes with nproc / N threads each)
#
# On a machine that other jobs keep busy, a process with several OpenMP threads can run many
# times slower than one with a single thread: pass SINGLE_THREADS=1 there.
set -euo pipefail
root=$1 repo=$2 out=$3; shift 3
backbones=("${@:-unet}")
steps=${STEPS:-400} batch=${BATCH:-16} nproc=${NPROC:-2} episodes=${EPISODES:-50} object=${OBJECT:-rect}
cores=$(nproc)
threads=$(( cores / nproc > 0 ? cores / nproc : 1 ))
common=(--policy.type=eam --dataset.repo_id="$repo" --dataset.root="$root" --policy.push_to_hub=false
        --policy.device=cpu --steps="$steps" --seed=1000 --num_workers=0 --save_freq="$steps"
        --log_freq=100 --wandb.enable=false)
mkdir -p "$out"

score() {  # ckpt eval_dir -> pc_success
  lerobot-eval --policy.path="$1" --env.type=eam_panda --env.object="$object" --env.live_camera=false \
    --eval.n_episodes="$episodes" --eval.batch_size=2 --seed=1000 --policy.device=cpu \
    --output_dir="$2" > "$2.log" 2>&1
  python -c "import json,sys; print(json.load(open(sys.argv[1]))['overall']['pc_success'])" "$2/eval_info.json"
}

for bb in "${backbones[@]}"; do
  for n in ${RUNS:-1 $nproc}; do
    run="$out/${bb}_p${n}"
    rm -rf "$run" "$run.eval"
    t0=$(date +%s.%N)
    if [ "$n" = 1 ]; then  # no launcher: LeRobot's Accelerator runs as a single process
      OMP_NUM_THREADS=${SINGLE_THREADS:-$cores} lerobot-train "${common[@]}" --policy.backbone="$bb" --batch_size="$batch" \
        --output_dir="$run" > "$run.log" 2>&1
    else
      accelerate launch --multi_gpu --num_processes "$n" --num_cpu_threads_per_process "$threads" \
        --main_process_port 0 "$(command -v lerobot-train)" "${common[@]}" --policy.backbone="$bb" \
        --batch_size=$(( batch / n )) --output_dir="$run" > "$run.log" 2>&1
    fi
    t1=$(date +%s.%N)
    eff=$(grep -o "Effective batch size: .*" "$run.log" | head -1)
    last=$(grep -o "step:$steps .*" "$run.log" | tail -1 | grep -o "decode_error_mm:[0-9.]*" || true)
    pc=$(score "$run/checkpoints/last/pretrained_model" "$run.eval")
    printf '%s processes=%s train_wall_s=%.0f (%s; %s) pc_success=%s\n' \
      "$bb" "$n" "$(echo "$t1 - $t0" | bc)" "$eff" "$last" "$pc" | tee -a "$out/summary.txt"
  done
done
