# Sourced by the GPU job scripts (study_gpu.sh, expert_gpu.sh, host_queue.sh, gpu_scaling.sh) with their WHEELS_DIR
# argument: the environment every one of them needs on a lent machine.
export PYTHONUNBUFFERED=1
# NVLink multicast stays off: a program using it can take a shared host's GPUs out of service (device notes).
export NCCL_NVLS_ENABLE=0 TORCH_SYMM_MEM_DISABLE_MULTICAST=1 NVSHMEM_DISABLE_NVLS=1
# cp312 wheels of the physics stack (mujoco, mujoco-mjx, brax, ...) for a machine that has jax but not them;
# installed once per machine into /tmp/site.
if [ -n "${1:-}" ] && [ ! -f /tmp/site/.installed ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "$1"/*.whl \
    && touch /tmp/site/.installed || { echo "wheel install failed"; exit 1; }
fi
[ -d /tmp/site ] && export PYTHONPATH=/tmp/site:$PWD
# The XLA compilation cache on the machine's disk: a resumed stretch skips most of the compile.
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=2
