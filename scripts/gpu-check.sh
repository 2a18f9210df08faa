#!/usr/bin/env bash
# The GPU path, run on a machine with an NVIDIA GPU: writes every table to one file.
#
#   bash scripts/gpu-check.sh [OUT.md]      (default: gpu-check.md)
#
# 1. the Taichi kernels against the numpy reference, on world.backend=cuda;
# 2. piloc bench sim on CUDA up to B=16384, beside the CPU at B=1024;
# 3. piloc bench train with simulator and network on the GPU, beside the CPU trainer;
# 4. three minutes of training of the default experiment on the GPU;
# 5. the shipped policy evaluated on the GPU and on the CPU (the same 250 scenarios);
# 6. the CUDA tests (tests/test_cuda.py), which fail rather than skip here.
# It sets up .venv with run.sh's steps first; on a machine without network, set
# PILOC_PYTHON to a Python that already has piloc and a CUDA build of torch
# installed. It stops at once when that torch cannot see a GPU. Each part's
# output goes to the file as it finishes, so a part that fails leaves the ones
# before it.
set -uo pipefail
cd "$(dirname "$0")/.."
out="$(realpath -m "${1:-gpu-check.md}")"
export TI_SKIP_VERSION_CHECK=ON
if [ -n "${PILOC_PYTHON:-}" ]; then
    python="$PILOC_PYTHON"
else
    bash run.sh install >/dev/null
    python=.venv/bin/python
fi
piloc() { "$python" -m piloc.cli "$@"; }
export PILOC_REQUIRE_GPU=1

section() { printf '\n## %s\n\n' "$1" >>"$out"; }
run_part() {  # title, command...: the command's stdout in the file, its exit status noted
    local title="$1"; shift
    section "$title"
    echo "\$ $*" | sed 's/^/    /' >>"$out"
    echo >>"$out"
    local started=$SECONDS
    "$@" >>"$out" 2>"$out.stderr"
    local status=$?
    echo >>"$out"
    echo "(exit status $status, $((SECONDS - started)) s)" >>"$out"
    if [ $status -ne 0 ]; then tail -5 "$out.stderr" | sed 's/^/    /' >>"$out"; fi
}

{
    echo "# piloc GPU check, $(date -u '+%Y-%m-%d %H:%M UTC')"
    echo
    echo "- GPU: $(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo 'nvidia-smi not found')"
    echo "- CPU: $(nproc) cores, $($python -c 'import platform; print(platform.processor() or platform.machine())')"
    echo "- $($python -c 'import torch, taichi; print(f"torch {torch.__version__} (CUDA in torch: {torch.cuda.is_available()}), taichi {taichi.__version__}")')"
} >"$out"
if ! "$python" -c 'import sys, torch; sys.exit(not torch.cuda.is_available())'; then
    echo "**Stopped: the torch of $python sees no CUDA GPU** (a CPU build, or no driver); nothing ran." >>"$out"
    echo "wrote $out (stopped: no CUDA in torch)"
    exit 1
fi

run_part "Kernels against the numpy reference on CUDA" $python -m piloc.sim.reference_check --backend cuda
run_part "Simulator on CUDA" piloc bench sim --backend cuda --sizes 1024 4096 16384 --repeats 1 --steps 60
run_part "Simulator on this machine's CPU" piloc bench sim --sizes 1024 --repeats 1 --steps 60
run_part "Training speed on the GPU (piloc bench train)" piloc bench train --repeats 1 \
    world.backend=cuda train.device=cuda
run_part "Training speed on this machine's CPU (piloc bench train)" piloc bench train --repeats 1
run="$(dirname "$out")/gpu-check-run"
rm -rf "$run"
run_part "Three minutes of training on the GPU" piloc train piloc --run-dir "$run" world.backend=cuda \
    train.device=cuda train.time_limit_minutes=3 train.total_env_steps=100000000 train.progress=false
{ echo "metrics.csv, the last rows (update, env_steps, agent_steps, wall_time, agent_steps_per_s, episodes):"
  tail -3 "$run/metrics.csv" 2>/dev/null | cut -d, -f1-6 | sed 's/^/    /'; } >>"$out"
run_part "The shipped policy evaluated on the GPU" piloc eval --policy checkpoint \
    --checkpoint piloc/policies/piloc.pt --out "$(dirname "$out")/gpu-check-eval-cuda" \
    world.backend=cuda eval.device=cuda
run_part "The shipped policy evaluated on the CPU" piloc eval --policy checkpoint \
    --checkpoint piloc/policies/piloc.pt --out "$(dirname "$out")/gpu-check-eval-cpu"
run_part "Episodes that differ between the two evaluations" "$python" -c '
import csv, sys
rows = [list(csv.DictReader(open(f"{sys.argv[1]}/gpu-check-eval-{where}/episodes.csv"))) for where in ("cuda", "cpu")]
differ = [a["scenario"] for a, b in zip(*rows) if (a["success"], a["steps"]) != (b["success"], b["steps"])]
print(f"{len(differ)} of {len(rows[0])} episodes differ in success or steps: {differ[:20]}")' "$(dirname "$out")"
run_part "With the hybrid fallback on the GPU" piloc eval --policy checkpoint --fallback hybrid \
    --checkpoint piloc/policies/piloc.pt --scenarios 64 --out "$(dirname "$out")/gpu-check-eval-hybrid" \
    world.backend=cuda eval.device=cuda
run_part "The CUDA tests" $python -m pytest -q -rs tests/test_cuda.py
echo "wrote $out"
