"""The CUDA backend: the kernels against the reference on a GPU, and clear errors everywhere else.

The GPU tests need an NVIDIA GPU that both torch and Taichi can use and are
skipped, with that reason, on the CPU-only machines CI runs on;
``scripts/gpu-check.sh`` runs the same checks and the benchmarks on a GPU.
Each runs in a fresh process, since Taichi starts on one backend per process.
"""

import os
import subprocess
import sys

import pytest
import torch

from piloc.sim.config import WorldConfig
from piloc.train.config import TrainConfig


def cuda_usable() -> bool:
    if not torch.cuda.is_available():
        return False
    probe = "import taichi as ti; ti.init(arch=ti.cuda); import sys; sys.exit(ti.lang.impl.current_cfg().arch != ti.cuda)"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


HAS_CUDA = cuda_usable()
needs_gpu = pytest.mark.skipif(not HAS_CUDA, reason="no NVIDIA GPU that torch and Taichi can use on this machine")


def run(*args, timeout=900):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          env={"TI_SKIP_VERSION_CHECK": "ON", **os.environ})


@needs_gpu
def test_cuda_kernels_match_the_reference():
    result = run("-m", "piloc.sim.reference_check", "--backend", "cuda", "--steps", "120")
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.count("| same |") == 6


@pytest.mark.skipif(HAS_CUDA, reason="this machine has a GPU; the error is for machines without one")
def test_cuda_without_a_gpu_is_a_clear_error():
    code = ("from piloc.config import load_config; from piloc.env.build import make_env; "
            "make_env(load_config('piloc', ['world.backend=cuda']), 2)")
    result = run("-c", code)
    assert result.returncode != 0
    assert "world.backend=cuda needs an NVIDIA GPU with CUDA" in result.stderr
    assert "use world.backend=cpu" in result.stderr


def test_the_trainer_and_evaluator_say_they_run_on_the_cpu(tmp_path):
    from piloc.config import load_config
    from piloc.eval.runner import evaluate
    from piloc.train.mappo import train

    with pytest.raises(ValueError, match="world.backend=cuda: the trainer runs on the CPU only"):
        train(TrainConfig(total_env_steps=8, num_envs=2, rollout_length=4, progress=False),
              WorldConfig(backend="cuda"), tmp_path / "run")
    with pytest.raises(ValueError, match="world.backend=cuda: the evaluator runs on the CPU only"):
        evaluate(load_config("piloc", ["world.backend=cuda"]), policy=None)


def test_world_backend_is_checked():
    from piloc.validation import ConfigError

    with pytest.raises(ConfigError, match="world.backend='gpu' is not known; allowed: cpu, cuda, vulkan"):
        WorldConfig(backend="gpu").validate()
