"""The CUDA backend: the kernels against the reference on a GPU, and clear errors everywhere else.

The GPU tests need an NVIDIA GPU that both torch and Taichi can use and are
skipped, with that reason, on the CPU-only machines CI runs on;
``scripts/gpu-check.sh`` runs the same checks and the benchmarks on a GPU.
Each runs in a fresh process, since Taichi starts on one backend per process.
"""

import os
import subprocess
import sys
from pathlib import Path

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
TESTS = Path(__file__).resolve().parent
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


@needs_gpu
def test_training_on_the_gpu_writes_a_policy_that_loads_on_the_cpu(tmp_path):
    """Simulator and network on CUDA: a few updates, finite metrics, a policy file that acts on the CPU."""
    code = f"""
import math, sys, torch
sys.path.insert(0, {str(TESTS)!r})
from small_world import WORLD, tiny_env
from piloc.train.config import TrainConfig
from piloc.train.mappo import train
from piloc.train.policy import load_policy
import dataclasses
world = dataclasses.replace(WORLD, backend="cuda")
cfg = TrainConfig(total_env_steps=4 * 8 * 3, num_envs=4, rollout_length=8, minibatches=2, checkpoint_every=1,
                  progress=False, validate_every=0, device="cuda")
row = train(cfg, world, {str(tmp_path / "run")!r}, env_factory=tiny_env)
assert row["update"] == 3 and all(math.isfinite(row[k]) for k in ("policy_loss", "value_loss", "entropy")), row
saved = torch.load({str(tmp_path / "run" / "policy.pt")!r}, weights_only=False)
assert all(value.device.type == "cpu" for value in saved["model"].values())
row = train(dataclasses.replace(cfg, total_env_steps=4 * 8 * 4, device="cpu"), world, {str(tmp_path / "run")!r},
            resume=True, env_factory=tiny_env)
assert row["update"] == 4, row
print("ok")
"""
    result = run("-c", code)
    assert result.returncode == 0 and "ok" in result.stdout, result.stdout + result.stderr


@needs_gpu
def test_the_evaluator_on_the_gpu_agrees_with_the_cpu(tmp_path):
    """The shipped policy, greedy, on 32 test scenarios: CUDA (simulator and network) against the CPU."""
    shipped = str(TESTS.parent / "piloc" / "policies" / "piloc.pt")
    common = ["eval", "--policy", "checkpoint", "--checkpoint", shipped, "--scenarios", "32",
              "eval.deterministic=true"]
    code = "import sys; from piloc.cli import main; sys.exit(main({args}))"
    outcomes = {}
    for label, extra in (("cpu", []), ("cuda", ["world.backend=cuda", "eval.device=cuda"])):
        out = tmp_path / label
        result = run("-c", code.format(args=[*common, "--out", str(out), *extra]))
        assert result.returncode == 0, result.stdout + result.stderr
        episodes = (out / "episodes.csv").read_text().splitlines()[1:]
        outcomes[label] = [line.split(",")[4] for line in episodes]  # the success column
    # Float rounding differs between the devices, so a greedy tie may break otherwise
    # in an episode or two; the simulator itself matches the reference bit for bit.
    differing = sum(a != b for a, b in zip(outcomes["cpu"], outcomes["cuda"]))
    assert differing <= 2, outcomes


@pytest.mark.skipif(HAS_CUDA, reason="this machine has a GPU; the errors are for machines without one")
def test_a_gpu_device_without_a_gpu_is_a_clear_error(tmp_path):
    from piloc.eval.policies import make_policy
    from piloc.train.mappo import train

    with pytest.raises(ValueError, match="train.device=cuda needs an NVIDIA GPU that torch can use.*use train.device=cpu"):
        train(TrainConfig(total_env_steps=8, num_envs=2, rollout_length=4, progress=False, device="cuda"),
              WorldConfig(), tmp_path / "run")
    with pytest.raises(ValueError, match="eval.device=cuda needs an NVIDIA GPU that torch can use.*use eval.device=cpu"):
        make_policy("checkpoint", str(TESTS.parent / "piloc" / "policies" / "piloc.pt"), device="cuda")


def test_the_off_policy_trainers_keep_to_the_cpu(tmp_path):
    from piloc.train.loop import start_env
    from piloc.train.mappo import Curriculum
    from piloc.validation import ConfigError

    with pytest.raises(ConfigError, match="train.device=cuda is for algo=mappo; algo=qmix keeps its networks"):
        TrainConfig(algo="qmix", device="cuda").validate()
    with pytest.raises(ValueError, match="world.backend=cuda: train.algo=masac runs its simulator on the CPU only"):
        start_env(TrainConfig(algo="masac"), WorldConfig(backend="cuda"), None, Curriculum())


def test_unknown_devices_are_refused():
    from piloc.eval.config import EvalConfig
    from piloc.train.device import torch_device
    from piloc.validation import ConfigError

    with pytest.raises(ConfigError, match="train.device='gpu' is not known; allowed: cpu, cuda"):
        TrainConfig(device="gpu").validate()
    with pytest.raises(ConfigError, match="eval.device='tpu' is not known; allowed: cpu, cuda"):
        EvalConfig(device="tpu").validate()
    with pytest.raises(ValueError, match="train.device='mps' is not known; allowed: cpu, cuda"):
        torch_device("mps", "train.device")


def test_world_backend_is_checked():
    from piloc.validation import ConfigError

    with pytest.raises(ConfigError, match="world.backend='gpu' is not known; allowed: cpu, cuda, vulkan"):
        WorldConfig(backend="gpu").validate()
