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
#: scripts/gpu-check.sh sets it, so that a GPU test fails there instead of skipping quietly.
REQUIRE_GPU = os.environ.get("PILOC_REQUIRE_GPU") == "1"
needs_gpu = pytest.mark.skipif(not HAS_CUDA and not REQUIRE_GPU,
                               reason="no NVIDIA GPU that torch and Taichi can use on this machine")


def run(*args, timeout=900, env=None):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          env={"TI_SKIP_VERSION_CHECK": "ON", **os.environ, **(env or {})})


def run_cli(argv: list[str], env=None):
    """``piloc ARGV`` in a fresh process (Taichi starts on one backend per process)."""
    return run("-c", f"import sys; from piloc.cli import main; sys.exit(main({argv!r}))", env=env)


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
@pytest.mark.parametrize("backend", ["cuda", "cpu"])
def test_training_on_the_gpu_writes_files_that_load_and_resume_on_the_cpu(tmp_path, backend):
    """The network on CUDA, the simulator on ``backend``: updates with validation, then the CPU takes over."""
    run_dir = str(tmp_path / "run")
    prelude = f"""
import dataclasses, math, sys, torch
sys.path.insert(0, {str(TESTS)!r})
from small_world import WORLD, tiny_env
from piloc.train.config import TrainConfig
from piloc.train.mappo import train
cfg = TrainConfig(total_env_steps=4 * 8 * 3, num_envs=4, rollout_length=8, minibatches=2, checkpoint_every=1,
                  progress=False, validate_every=1, validation_scenarios=4, device="cuda")
"""
    on_gpu = prelude + f"""
row = train(cfg, dataclasses.replace(WORLD, backend={backend!r}), {run_dir!r}, env_factory=tiny_env)
assert row["update"] == 3, row
assert all(math.isfinite(row[k]) for k in ("policy_loss", "value_loss", "entropy", "val_success_rate")), row
print("ok")
"""
    result = run("-c", on_gpu)
    assert result.returncode == 0 and "ok" in result.stdout, result.stdout + result.stderr
    # A process that sees no GPU: plain torch.load of every file, a policy acting, the run resumed.
    on_cpu = prelude + f"""
assert not torch.cuda.is_available()
for name in ("policy.pt", "policy-best.pt", "checkpoint.pt"):
    torch.load({run_dir!r} + "/" + name, weights_only=False)
from piloc.train.policy import load_policy
observation = tiny_env(WORLD, 3).reset(seed=0)
assert load_policy({run_dir!r} + "/policy.pt").act(observation, deterministic=False).shape == (3, 2)
row = train(dataclasses.replace(cfg, total_env_steps=4 * 8 * 4, device="cpu"), WORLD, {run_dir!r}, resume=True,
            env_factory=tiny_env)
assert row["update"] == 4, row
print("ok")
"""
    result = run("-c", on_cpu, env={"CUDA_VISIBLE_DEVICES": ""})
    assert result.returncode == 0 and "ok" in result.stdout, result.stdout + result.stderr


@needs_gpu
def test_the_evaluator_on_the_gpu_agrees_with_the_cpu(tmp_path):
    """The shipped policy, greedy, on 32 test scenarios: CUDA (simulator and network) against the CPU."""
    shipped = str(TESTS.parent / "piloc" / "policies" / "piloc.pt")
    common = ["eval", "--policy", "checkpoint", "--checkpoint", shipped, "--scenarios", "32",
              "eval.deterministic=true"]
    on_gpu = ["world.backend=cuda", "eval.device=cuda"]
    outcomes = {}
    for label, extra in (("cpu", []), ("cuda", on_gpu)):
        out = tmp_path / label
        # Exact float32 on the GPU too (no TF32 in cuDNN's convolutions).
        result = run_cli([*common, "--out", str(out), *extra], env={"NVIDIA_TF32_OVERRIDE": "0"})
        assert result.returncode == 0, result.stdout + result.stderr
        episodes = (out / "episodes.csv").read_text().splitlines()[1:]
        outcomes[label] = [line.split(",")[4] for line in episodes]  # the success column
    # Float rounding differs between the devices, so a greedy tie may break otherwise
    # in an episode or two; the simulator itself matches the reference bit for bit.
    differing = sum(a != b for a, b in zip(outcomes["cpu"], outcomes["cuda"]))
    assert differing <= 2, outcomes
    # Sampled actions, the hybrid fallback and the omniscient reference run on the GPU too.
    for extra in (["--policy", "checkpoint", "--checkpoint", shipped],
                  ["--policy", "checkpoint", "--checkpoint", shipped, "--fallback", "hybrid"],
                  ["--policy", "omniscient"], ["--policy", "frontier"]):
        result = run_cli(["eval", *extra, "--scenarios", "8", "--out", str(tmp_path / "other"), *on_gpu])
        assert result.returncode == 0, extra + [result.stdout + result.stderr]


@pytest.mark.skipif(HAS_CUDA, reason="this machine has a GPU; the errors are for machines without one")
def test_a_gpu_device_without_a_gpu_is_a_clear_error(tmp_path):
    from piloc.eval.policies import make_policy
    from piloc.train.mappo import train

    with pytest.raises(ValueError, match="train.device=cuda needs an NVIDIA GPU that torch can use.*use train.device=cpu"):
        train(TrainConfig(total_env_steps=8, num_envs=2, rollout_length=4, minibatches=2, progress=False, device="cuda"),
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


def test_vulkan_is_for_the_simulator_only():
    from piloc.config import load_config
    from piloc.eval.runner import evaluate
    from piloc.train.loop import start_env
    from piloc.train.mappo import Curriculum

    with pytest.raises(ValueError, match="world.backend=vulkan: the trainer runs on world.backend=cpu or cuda"):
        start_env(TrainConfig(), WorldConfig(backend="vulkan"), None, Curriculum())
    with pytest.raises(ValueError, match="world.backend=vulkan: the evaluator runs on world.backend=cpu or cuda"):
        evaluate(load_config("piloc", ["world.backend=vulkan"]), policy=None)


def test_checkpoint_contents_go_to_the_cpu_without_copying_cpu_tensors():
    from collections import namedtuple

    from piloc.train.device import on_cpu

    Pair = namedtuple("Pair", "a b")
    weights = torch.ones(3)
    state = {"model": {"w": weights}, "rng": (1, [2, torch.zeros(2)]), "pair": Pair(weights, "x"), "n": 4}
    moved = on_cpu(state)
    assert moved["model"]["w"] is weights, "a CPU tensor is kept, not copied"
    assert isinstance(moved["rng"], tuple) and torch.equal(moved["rng"][1][1], torch.zeros(2))
    assert isinstance(moved["pair"], Pair) and moved["pair"].a is weights and moved["n"] == 4
