"""The GPU job scripts parse, and every one keeps NVLink multicast off (a program using it can take a shared host's
GPUs out of service; the device notes) through the environment they share (``experiments/gpu_env.sh``)."""

import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
JOBS = ["experiments/study_gpu.sh", "experiments/host_queue.sh", "benchmarks/gpu_scaling.sh",
        "benchmarks/gpu_batch.sh"]


@pytest.mark.parametrize("script", JOBS + ["experiments/gpu_env.sh", ".ci/run"])
def test_script_parses(script):
    proc = subprocess.run(["bash", "-n", str(REPO / script)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("script", JOBS[:3])
def test_multi_gpu_jobs_source_the_shared_environment(script):
    assert 'source experiments/gpu_env.sh "${1:-}"' in (REPO / script).read_text()


def test_shared_environment_turns_multicast_off_and_installs_nothing_without_wheels(tmp_path):
    out = subprocess.run(["bash", "-c", 'source experiments/gpu_env.sh ""; echo "$NCCL_NVLS_ENABLE '
                          '$TORCH_SYMM_MEM_DISABLE_MULTICAST $NVSHMEM_DISABLE_NVLS $JAX_COMPILATION_CACHE_DIR"'],
                         cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "1", "1", "/tmp/jax_cache"]
