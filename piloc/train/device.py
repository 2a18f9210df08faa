"""Where the networks compute: ``train.device`` and ``eval.device``.

The simulator runs where ``world.backend`` says (Taichi's CPU or CUDA
backend); the actor-critic, its optimiser and the rollout storage live on
the torch device named here. The two are independent: the network's
inputs are cut where the simulator's tensors are (the view kernels run on
Taichi's backend) and then moved to the network's device, and actions come
back to the simulator's. With both on ``cuda`` nothing crosses the bus but
the sampled actions' logits.

Sampling stays on the CPU with the trainer's own ``torch.Generator``:
the logits of one step are ``[B, U, 4]`` floats, so moving them costs
nothing worth measuring, and the same seed draws the same stream on every
device (results still differ across devices in the float rounding of the
network itself).
"""

from __future__ import annotations

import torch

from piloc.train.config import DEVICES


def torch_device(name: str, key: str) -> torch.device:
    """The torch device called ``name`` ("cpu" or "cuda"), refusing a GPU this machine lacks.

    Args:
        name: the setting's value.
        key: the setting's dotted name (``train.device``), for the message.
    Raises:
        ValueError: for an unknown name, or ``cuda`` where torch finds no usable GPU.
    """
    if name not in DEVICES:
        raise ValueError(f"{key}={name!r} is not known; allowed: {', '.join(DEVICES)}")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{key}=cuda needs an NVIDIA GPU that torch can use, and torch {torch.__version__} "
                         f"finds none on this machine (torch.cuda.is_available() is False): use {key}=cpu")
    return torch.device(name)


def exact_float32(device: torch.device, precision: str):
    """Make ``precision="float32"`` mean float32 on a GPU; returns a function that restores torch's settings.

    cuDNN's convolutions use TF32 (a 10-bit mantissa) by default, so a
    "float32" run on a GPU would round far more coarsely than on the CPU.
    A no-op on the CPU and under bfloat16.
    """
    if device.type != "cuda" or precision != "float32":
        return lambda: None
    before = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False

    def restore() -> None:
        torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = before

    return restore


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of a module's first parameter (the CPU for a module without any)."""
    for parameter in module.parameters():
        return parameter.device
    return torch.device("cpu")


def on_cpu(value):
    """``value`` (nested dicts, lists, tuples) with every tensor on the CPU; CPU tensors are kept, not copied."""
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, dict):
        return {key: on_cpu(item) for key, item in value.items()}
    if isinstance(value, tuple) and hasattr(value, "_fields"):  # a named tuple
        return type(value)(*(on_cpu(item) for item in value))
    if isinstance(value, (list, tuple)):
        return type(value)(on_cpu(item) for item in value)
    return value


def moved(tensors: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """``tensors`` on ``device``; the same tensors, not copies, where they already are there."""
    # Blocking copies: a non-blocking copy from the GPU could be read before it lands.
    return {key: value.to(device) for key, value in tensors.items()}
