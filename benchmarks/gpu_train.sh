#!/bin/sh
# The full-size sim-to-real recipe on one GPU, ROS-free, about 10 minutes end to end:
#   1. the synthetic world (config/train_synthetic.yaml: supervised warm-up, then the paper's
#      loss) at 192x640 with the full-width ResNet18 encoder and the paper's egomotion
#      channels, AMP, rendered on the fly by the machine's CPU cores (DataLoader workers);
#   2. self-supervised fine-tuning of that model on the real frames only
#      (config/train_bag.yaml: the KITTI 06 excerpt bag and the real-video bag, the last
#      20 % of each held back for validation);
#   3. `tcsfm eval` of both models on the real evaluation frames (KITTI odometry 01, the
#      KITTI LiDAR depth frames), never trained on, plus the held-out synthetic routes (frozen
#      at 64x192, so upsampled for this model: a check of the synthetic cost, not a benchmark).
# Usage, from anywhere, on a machine with a CUDA GPU and the shared data beside the checkout
# (or TCSFM_SHARED_DIR=/path/to/shared):
#     benchmarks/gpu_train.sh [OUT]            (default: $OUT, else out/gpu_train)
#     benchmarks/gpu_train.sh --smoke [OUT]    (tiny sizes, a few steps, on the CPU: the test)
#     PYTHON=/path/to/python SYN_STEPS=1500 REAL_STEPS=300 benchmarks/gpu_train.sh
# Writes OUT/synthetic/ and OUT/real/ (training runs: checkpoints, metrics.jsonl,
# data_report.txt), OUT/eval_synthetic/ and OUT/eval_real/ (eval.md, eval.json), OUT/*.log and
# OUT/summary.md (the stages' wall times and commands).
set -euf  # no globbing: the overrides hold [..] lists
here=$(cd "$(dirname "$0")/.." && pwd)
smoke=0
if [ "${1:-}" = "--smoke" ]; then
    smoke=1
    shift
fi
out=${1:-${OUT:-$here/out/gpu_train}}
py=${PYTHON:-python3}
if [ -x "$here/.venv/bin/python" ] && [ -z "${PYTHON:-}" ]; then
    py=$here/.venv/bin/python
fi
data=${TCSFM_SHARED_DIR:-$here/../shared}/data
for need in bags/kitti06_0-50/kitti06_0-50.mcap real_video/udacity_highway_clip/bag \
        kitti_odometry kitti_raw_depth; do
    [ -e "$data/$need" ] || { echo "gpu_train.sh: $data/$need not found (set TCSFM_SHARED_DIR)" >&2; exit 2; }
done
"$py" -c 'import torch, numpy, cv2, yaml, rosbags' 2>/dev/null || {
    echo "gpu_train.sh: $py lacks torch, numpy, opencv, pyyaml or rosbags" >&2; exit 2; }
cores=$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 2)
if [ "$smoke" = 1 ]; then
    device=cpu
    workers=0
    threads=1
    syn_steps=${SYN_STEPS:-2}
    real_steps=${REAL_STEPS:-2}
    model="model.image_height=64 model.image_width=192 model.encoder_width=8
        model.egomotion_channels=[8,8,16,16,32,32,32] egomotion.iterations=2"
    syn="data.train_sequences=[0] data.val_sequences=[] data.frames=8 data.moving_objects=0
        train.batch_size=2 train.supervised_warmup_steps=1 train.image_every=0"
    real="train.batch_size=2 train.image_every=0 data.max_frames=20"
    modes=2/2
    heldout=""
else
    device=cuda
    "$py" -c 'import torch, sys; sys.exit(not torch.cuda.is_available())' || {
        echo "gpu_train.sh: torch sees no CUDA device (use --smoke on a CPU)" >&2; exit 2; }
    workers=$((cores > 16 ? 15 : cores - 1))
    threads=$((cores > 4 ? 4 : 1))
    syn_steps=${SYN_STEPS:-1500}
    real_steps=${REAL_STEPS:-300}
    model="model.image_height=192 model.image_width=640 model.encoder_width=64
        model.egomotion_channels=[16,32,64,128,256,256,256] egomotion.iterations=4"
    syn="train.batch_size=8 train.supervised_warmup_steps=$((syn_steps / 5))
        train.val_every=500 train.checkpoint_every=500 train.image_every=500"
    real="train.batch_size=8 train.val_every=100 train.checkpoint_every=100"
    modes=4/4
    heldout=1
fi
mkdir -p "$out"
cd "$here"
tcsfm() {
    PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}" "$py" -m tcsfm_ros.cli.main "$@"
}
now() { date +%s; }
summary=$out/summary.md
printf '# gpu_train.sh%s\n\ndevice %s, %s CPU cores, %s DataLoader workers\n\n' \
    "$([ "$smoke" = 1 ] && echo ' --smoke')" "$device" "$cores" "$workers" > "$summary"
if [ -n "$heldout" ]; then  # the frozen held-out routes, rendered on the CPU meanwhile
    tcsfm synth --heldout config/heldout_synthetic.yaml --out "$out/heldout" \
        > "$out/heldout.log" 2>&1 &
    heldout_pid=$!
fi
start=$(now)
# shellcheck disable=SC2086  # the option lists are word-split on purpose
tcsfm train --config config/train_synthetic.yaml --out "$out/synthetic" --device "$device" \
    --threads "$threads" --no-progress $model $syn train.steps="$syn_steps" \
    data.num_workers="$workers" train.amp=true > "$out/synthetic.log" 2>&1 \
    || { tail -5 "$out/synthetic.log" >&2; exit 1; }
mid=$(now)
# shellcheck disable=SC2086
tcsfm train --config config/train_bag.yaml --out "$out/real" --device "$device" \
    --threads "$threads" --no-progress $model $real train.steps="$real_steps" \
    data.root="$data" \
    'data.train_sequences=[bags/kitti06_0-50/kitti06_0-50.mcap,real_video/udacity_highway_clip/bag]' \
    train.init_checkpoint="$out/synthetic/checkpoints/last.pt" train.amp=true \
    > "$out/real.log" 2>&1 || { tail -5 "$out/real.log" >&2; exit 1; }
trained=$(now)
set --
if [ -n "$heldout" ]; then
    wait "$heldout_pid" || { tail -5 "$out/heldout.log" >&2; exit 1; }
    set -- --heldout config/heldout_synthetic.yaml --heldout-root "$out/heldout"
fi
for stage in synthetic real; do
    tcsfm eval --model "$out/$stage/checkpoints/last.pt" --kitti "$data/kitti_odometry" \
        --kitti-sequences 01 --depth "$data/kitti_raw_depth" --modes "$modes" --baselines \
        --device "$device" --set inference.threads="$threads" --quiet --out "$out/eval_$stage" "$@" \
        > "$out/eval_$stage.log" 2>&1 || { tail -5 "$out/eval_$stage.log" >&2; exit 1; }
done
done_at=$(now)
{
    printf '| stage | wall s |\n|---|---|\n'
    printf '| synthetic, %s steps | %s |\n' "$syn_steps" "$((mid - start))"
    printf '| real frames, %s steps | %s |\n' "$real_steps" "$((trained - mid))"
    printf '| tcsfm eval, both models | %s |\n' "$((done_at - trained))"
    printf '| total | %s |\n\n' "$((done_at - start))"
    printf 'Data:\n\n'
    sed 's/^/    /' "$out/real/data_report.txt"
    printf '\nResults: eval_synthetic/eval.md, eval_real/eval.md\n'
} >> "$summary"
echo "gpu_train.sh: done in $((done_at - start)) s; $summary"
