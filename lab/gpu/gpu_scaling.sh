#!/usr/bin/env bash
# The seeds over several GPUs of one host, deadline-guarded for a machine held minutes at a time: the scaling
# benchmark (the same 24-lane group on 1, 2, 4, ... GPUs, with one-GPU runs at each per-device load), then the
# host projection of the paper's grid from what was measured. Records go to OUT (default benchmarks/results).
#
#   DEADLINE=570 OUT=/some/dir bash lab/gpu/gpu_scaling.sh [WHEELS_DIR]
#
# On a one-GPU machine it records the one-GPU baseline the same way (device counts are capped at what is
# visible). WHEELS_DIR: cp312 wheels of the physics stack for a machine that has jax but not mujoco/mjx/brax.
set -o pipefail
# NVLink multicast stays off (gpu_env.sh); seeds are independent, so nothing here should talk over NCCL at all
# (the benchmark counts the collectives).
export JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32
DEADLINE=${DEADLINE:-570}
OUT=${OUT:-benchmarks/results}
START=$(date +%s)
mkdir -p "$OUT"
# shellcheck source=lab/gpu/gpu_env.sh
source lab/gpu/gpu_env.sh "${1:-}"
nvidia-smi --query-gpu=index,name,memory.total,driver_version --format=csv | tee "$OUT/gpus.txt"
nvidia-smi topo -m 2>/dev/null | tee -a "$OUT/gpus.txt"

run_for() {  # SECONDS cmd...: cmd under a timeout, if at least SECONDS of DEADLINE remain
  local need=$1; shift
  local left=$(( DEADLINE - ($(date +%s) - START) ))
  if [ "$left" -lt "$need" ]; then echo "SKIP ($left s left): $*"; return; fi
  echo "== $(date +%T) [$left s left] $*"
  timeout $(( left - 5 )) "$@" 2>&1 | tee -a "$OUT/scaling_log.txt"
}
S="python3 -m benchmarks.scaling --task PickCube --robot panda --lanes 24 --out $OUT/scaling.json"
# The prefill shape first (72 of the 119 variants; saturates one GPU at few lanes), then the SAC shape. One
# prefill iteration is 320 updates per lane (UTD 5 x 64 env steps): 24 lanes take ~13 s of one H100 per call.
run_for 240 $S --variant demos-prefill-none-none --iterations 1 --repeats 2
run_for 180 $S --variant none-none-none-none --iterations 2 --repeats 3
N=$(python3 -c "import jax; print(jax.device_count())")
run_for 30 python3 -m experiments.cli plan --study paper_grid --devices "$N" --scaling "$OUT/scaling.json" \
  --out "$OUT/paper_grid_${N}gpu.json"
echo "total $(( $(date +%s) - START )) s"
