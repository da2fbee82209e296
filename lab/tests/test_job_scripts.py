"""The GPU job scripts parse, and every one keeps NVLink multicast off (a program using it can take a shared host's
GPUs out of service; the device notes) through the environment they share (``lab/gpu/gpu_env.sh``)."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
JOBS = [
    "lab/gpu/study_gpu.sh",
    "lab/gpu/host_queue.sh",
    "lab/gpu/gpu_scaling.sh",
    "lab/gpu/expert_gpu.sh",
    "lab/gpu/gpu_batch.sh",
    "lab/gpu/pickcube_study.sh",
]


@pytest.mark.parametrize("script", JOBS + ["lab/gpu/gpu_env.sh", "lab/gpu/gpu_wheels.sh", ".ci/run"])
def test_script_parses(script):
    proc = subprocess.run(["bash", "-n", str(REPO / script)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("script", JOBS[:4])
def test_multi_gpu_jobs_source_the_shared_environment(script):
    assert 'source lab/gpu/gpu_env.sh "${1:-}"' in (REPO / script).read_text()


def test_shared_environment_turns_multicast_off_and_installs_nothing_without_wheels(tmp_path):
    out = subprocess.run(
        [
            "bash",
            "-c",
            'source lab/gpu/gpu_env.sh ""; echo "$NCCL_NVLS_ENABLE '
            '$TORCH_SYMM_MEM_DISABLE_MULTICAST $NVSHMEM_DISABLE_NVLS $JAX_COMPILATION_CACHE_DIR"',
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert out == ["0", "1", "1", "/tmp/jax_cache"]


def test_study_job_passes_the_budget_left_and_stops_when_no_arm_fits(tmp_path):
    """The GPU job's BUDGET reaches `rdrl arm --next --budget-minutes` as minutes left (less a minute for later
    transfers); when no queued arm fits, it stops without running one (no GPU needed to get there)."""
    toy = tmp_path / "toy_v1.toml"
    toy.write_text(
        'name = "toy_budget_v1"\nsettings = ["PointReach"]\nvariants = ["none-none-none-none"]\n'
        "seeds = 1\nsteps = 1000\n"
    )
    env = {
        **os.environ,
        "STUDY": str(toy),
        "DEADLINE": "300",
        "BUDGET": "0.5",
        "OUT_DIR": str(tmp_path / "out"),
        "PATH": f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}",
    }
    proc = subprocess.run(
        ["bash", "lab/gpu/study_gpu.sh"], cwd=REPO, env=env, capture_output=True, text=True, timeout=240
    )
    log = (tmp_path / "out" / "study_log.txt").read_text()
    passed = re.search(r"--budget-minutes (-?[0-9.]+)", log)
    assert passed, proc.stdout + proc.stderr
    assert -0.7 < float(passed.group(1)) <= -0.5  # 0.5 left, less the seconds run and the minute for transfers
    assert f"no missing arm or seed part of toy_budget_v1 fits {passed.group(1)} minutes" in log
    assert "arm exited" not in log and not (REPO / "results" / "toy_budget_v1").exists()
