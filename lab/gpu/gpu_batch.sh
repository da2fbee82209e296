#!/usr/bin/env bash
# Every GPU benchmark of the open issues in one deadline-guarded batch, for a device machine that is held
# for minutes at a time: each step runs only if enough of DEADLINE is left and is cut off before it, so
# whatever finished is kept. Records go to OUT (default benchmarks/results), appended as JSON.
#
#   DEADLINE=570 OUT=/some/dir bash lab/gpu/gpu_batch.sh [WHEELS_DIR]
#
# WHEELS_DIR (optional): cp312 wheels to install first with --no-deps (mujoco-core, mujoco, mujoco-mjx,
# brax, trimesh, ...) on a machine that has jax but not the physics stack.
set -o pipefail
export PYTHONUNBUFFERED=1
DEADLINE=${DEADLINE:-570}
OUT=${OUT:-benchmarks/results}
START=$(date +%s)
mkdir -p "$OUT"
if [ -n "$1" ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "$1"/*.whl \
    || { echo "wheel install failed"; exit 1; }
  export PYTHONPATH=/tmp/site:$PWD
fi
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,driver_version --format=csv | tee "$OUT/gpu.txt"
python3 -c "import jax, mujoco, mujoco.mjx, brax; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" \
  | tee -a "$OUT/gpu.txt"

# run_for SECONDS cmd...: cmd under a timeout, if at least SECONDS of DEADLINE remain.
run_for() {
  local need=$1; shift
  local left=$(( DEADLINE - ($(date +%s) - START) ))
  if [ "$left" -lt "$need" ]; then echo "SKIP ($left s left): $*"; return; fi
  echo "== $(date +%T) [$left s left] $*"
  timeout $(( left - 5 )) "$@" 2>&1 | tee -a "$OUT/log.txt"
}
envb() {  # TASK ROBOT NUM_ENVS [NEED_S [more env_throughput args]]: MJX physics with full float32 matmuls
  JAX_DEFAULT_MATMUL_PRECISION=float32 run_for "${4:-70}" python3 -m benchmarks.env_throughput --tasks "$1" --robots "$2" \
    --num-envs "$3" --out "$OUT/env_throughput.json" "${@:5}"  # a later --out wins
}
envd() { envb "$1" "$2" "$3" 150 --drive validated exact resolve; }  # what the PhysX drive emulation costs
P22=iterations=2,ls_iterations=2  # solver settings that pass every validation gate on CPU (docs/validation.md)

# All but the drive probes (envd) were measured on one H100 on 2026-12-15 (benchmarks/results, benchmarks/NOTES.md).
# Targets first, then the profiles (command buffers off, so that kernels show one by one), then the rest.
NOCB=--xla_gpu_enable_command_buffer=
U="python3 -m benchmarks.update_throughput --out $OUT/update_throughput.json --steps-per-call 20 --repeats 3"
for cfg in "PickCube panda 4096" "PickCube xarm6 4096"; do envb $cfg; done
JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 run_for 60 $U --seeds 1 8 32 --shapes sac
JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 XLA_FLAGS=$NOCB run_for 50 $U --seeds 32 --shapes sac --profile \
  --out "$OUT/update_profile.json"
XLA_FLAGS=$NOCB envb PickCube panda 4096 80 --profile --out "$OUT/env_profile.json"
# What the paper's layer pieces cost, the naive flax reference shape, each half of the update.
JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 run_for 60 $U --seeds 32 --shapes sac --bodies mish-bf16 relu-noln mish-fused
JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 run_for 40 $U --seeds 32 --shapes naive --bodies relu-noln
JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 run_for 50 $U --seeds 32 --shapes sac --parts critic actor
JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 run_for 60 $U --seeds 1 8 32 --shapes prefill
# Issues 3 and 4: the old physics for comparison, the drive emulation's cost, then the whole grid.
envb PickCube panda 4096 130 --physics iterations=4,ls_iterations=8,max_contact_points=-1 $P22,max_contact_points=-1
envd PickCube panda 4096
for cfg in "PushCube panda 4096" "StackCube panda 4096" "PushCube xarm6 4096" "StackCube xarm6 4096" \
           "PickCube panda 1024" "PickCube panda 8192" "PickCube xarm6 1024" "PickCube xarm6 8192" \
           "PushCube panda 1024" "PushCube panda 8192" "StackCube panda 1024" "StackCube panda 8192" \
           "PushCube xarm6 1024" "PushCube xarm6 8192" "StackCube xarm6 1024" "StackCube xarm6 8192"; do
  envb $cfg
done
echo "total $(( $(date +%s) - START )) s"
