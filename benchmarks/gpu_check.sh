#!/usr/bin/env bash
# The GPU check of the performance benchmark, in one call on a GPU machine
# (about 8 minutes on an H100):
#
#   bash benchmarks/gpu_check.sh            # writes into $OUT, or results/bench/gpu without it
#
# 1. the card, driver and torch; 2. the CUDA parity tests (tests/test_cuda.py) and the point-op
# tests; 3. the benchmark on CUDA in float32 (with the naive port and KITTI scale), with bf16
# autocast, and with torch.compile of the shared MLPs. Every stage has its own time limit, so a
# stage that hangs still leaves the others' files. Needs torch, numpy, scipy, pyyaml, tqdm and
# pytest, all of which the lent machines' image has; trimesh and pyvista are not needed.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-results/bench/gpu}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1

{
    nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv
    python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.get_device_name())"
} > "$out/card.txt" 2>&1

timeout 90 python -m pytest -q -p no:cacheprovider tests/test_cuda.py tests/test_ops.py > "$out/tests.txt" 2>&1
echo "tests exit $?" >> "$out/tests.txt"

stage() {  # stage NAME LIMIT_S ARGS...: one benchmark run, its table in NAME.txt, its JSON in NAME.json
    local name=$1 limit=$2
    shift 2
    timeout "$limit" python -m metareg bench --device cuda --preset paper --json "$out/$name.json" "$@" \
        > "$out/$name.txt" 2>&1
    echo "exit $?" >> "$out/$name.txt"
}
stage cuda_fp32 210
stage cuda_bf16 90 --bf16 --no-naive --no-kitti --throughput-preset none
stage cuda_compile 120 --compile --no-naive --no-kitti --throughput-preset none
tail -n 3 "$out"/*.txt
