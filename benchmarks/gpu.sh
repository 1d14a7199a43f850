#!/bin/sh
# GPU figures for benchmarks/results.md: the `speed` section of `tcsfm bench` on CUDA.
#
# ROS-free core only (torch, numpy, opencv; no ROS wheels, no rclpy), under 6 minutes.
# Usage, from anywhere on a machine with a CUDA GPU:
#     benchmarks/gpu.sh [OUT_DIR]            (default OUT_DIR: benchmarks/)
#     PYTHON=/path/to/python benchmarks/gpu.sh
# Writes OUT_DIR/gpu_<card>.json (the card's name is in the file name and in the JSON); commit
# it next to results.json and rerun `tcsfm bench` (or `make bench`) to put it in results.md.
# Timing: CUDA events around each sample after a synchronize; reference rates: a bf16 8192^3
# and an fp32 2048^3 matmul measured in the same run.
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$here/benchmarks}
py=${PYTHON:-python3}
if [ -x "$here/.venv/bin/python" ] && [ -z "${PYTHON:-}" ]; then
    # The checkout's venv, if it has a CUDA build of torch; else the system python.
    if "$here/.venv/bin/python" -c 'import torch, sys; sys.exit(not torch.cuda.is_available())' \
            2>/dev/null; then
        py=$here/.venv/bin/python
    fi
fi
"$py" - <<'PYEOF'
import importlib, sys
missing = [m for m in ('torch', 'numpy', 'cv2') if importlib.util.find_spec(m) is None]
if missing:
    sys.exit(f'gpu.sh: missing Python modules {missing} (pip install torch numpy '
             'opencv-python-headless)')
import torch
if not torch.cuda.is_available():
    sys.exit('gpu.sh: torch sees no CUDA device')
print(f'gpu.sh: {torch.cuda.get_device_name(0)}, torch {torch.__version__}', flush=True)
PYEOF
card=$("$py" -c 'import re, torch; print(re.sub(r"[^A-Za-z0-9]+", "_", torch.cuda.get_device_name(0)).strip("_"))')
mkdir -p "$out"
cd "$here"
PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}" timeout 350 "$py" -m tcsfm_ros.cli.bench \
    --sections speed --device cuda --threads "${THREADS:-4}" --out "$out" --name "gpu_$card" \
    --no-markdown
echo "gpu.sh: wrote $out/gpu_$card.json"
