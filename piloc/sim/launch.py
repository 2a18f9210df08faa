"""Launching a Taichi kernel with its state arrays bound once.

Taichi's public call path inspects every argument on every launch: for a
torch tensor it looks up the dtype, checks contiguity and device, and builds
the argument record, which costs about 23 us per tensor on this project's
2-core machine, against 20 us for the launch itself. The simulator passes
the same state tensors on every step, so :class:`BoundKernel` checks them
once and, per call, checks only the arguments that change (the actions,
the masks and the phase flags), then fills a fresh launch context with
every argument's address directly, as Taichi's own path does.

This uses three of Taichi's internal objects (the kernel, its launch
context and the program's compile-and-launch calls), as they are in
taichi 1.7.4. It is **off by default**: in test runs that compile many
world shapes in one process it crashed the process (a segmentation fault
inside Taichi's launch) three times in about twenty runs, and a crash cannot
be caught and fallen back from; in single-shape training runs it never
did. The public path has since crashed the same way, rarely, in test
workers; a likely cause of both, an out-of-bounds read in the sensing
kernel, was found and fixed on 2026-12-22 (``tests/conftest.py``), and one
whole suite run with bound launches on crashed nowhere, so the bound path
may well not be at fault; it stays off until more runs have shown that.
``PILOC_BOUND_LAUNCH=1`` turns it on, guarded three ways:

* it binds only under exactly that Taichi version (:data:`BOUND_TAICHI_VERSION`);
* before the first binding in a process it checks itself: a small probe
  kernel is launched both ways and must write the same values
  (:func:`bound_path_works`);
* any error of a bound launch switches that kernel to the public path for
  good, with a warning, and the launch is made there.

Where it does not bind (the default, another version, a failed probe, a
backend that copies arrays in and out at each launch) the public call path
runs, and results never depend on which path ran (``tests/test_sim_launch.py``).
The public path costs more per step: on a 2-core 2.0 GHz Xeon, `piloc bench
sim` measured the bare step at 11.7 ms with public launches and 9.2 ms bound
at B = 1024 (175 k against 223 k agent-steps/s), and training's simulator
share at 1.9% against 1.2% (docs/explanation/performance.md). Tensors bound at fixed positions must keep
their storage: the simulator exposes them as read-only attributes.
"""

from __future__ import annotations

import functools
import os
import time
import warnings
from typing import Sequence

import torch

#: Set to "1" to use bound launches (see the module doc for why they are off by default).
BOUND_LAUNCH_VARIABLE = "PILOC_BOUND_LAUNCH"
#: The Taichi version whose internals the bound launch was written for.
BOUND_TAICHI_VERSION = (1, 7, 4)


class BoundKernel:
    """A kernel whose arguments are fixed except at the ``varying`` positions.

    Args:
        kernel: a ``@ti.kernel`` with no template arguments.
        args: one value per kernel argument, in order. Tensors at fixed
            positions must keep their storage (this object keeps them alive
            and passes the addresses it read at binding).
        varying: positions given anew at each call, in this order. The
            values in ``args`` there are samples: a later tensor must have
            the sample's dtype, shape and device, and be contiguous.
    """

    def __init__(self, kernel, args: Sequence, varying: Sequence[int] = ()):
        self._kernel = kernel
        self._args = list(args)
        self._varying = tuple(varying)
        self._samples = {i: _signature(self._args[i]) for i in self._varying}
        plain = os.environ.get(BOUND_LAUNCH_VARIABLE) != "1" or not bound_path_works()
        self._bound = None if plain else _bind(kernel, self._args, self._varying)
        #: Wall time spent in calls, in seconds (launch and, on the CPU, where
        #: launches return when the kernel is done, its execution).
        self.seconds = 0.0

    @property
    def is_bound(self) -> bool:
        """True when calls skip Taichi's argument inspection."""
        return self._bound is not None

    def __call__(self, *values) -> None:
        start = time.perf_counter()
        try:
            self._launch(values)
        finally:
            self.seconds += time.perf_counter() - start

    def _launch(self, values) -> None:
        if len(values) != len(self._varying):
            raise TypeError(f"expected {len(self._varying)} varying arguments, got {len(values)}")
        for position, value in zip(self._varying, values):
            if _signature(value) != self._samples[position]:
                raise ValueError(
                    f"argument {position} of {self._kernel.__name__} must be {self._samples[position]}, "
                    f"got {_signature(value)}"
                )
            if isinstance(value, torch.Tensor) and not value.is_contiguous():
                raise ValueError(f"argument {position} of {self._kernel.__name__} must be contiguous")
        if self._bound is not None:
            try:
                self._launch_bound(values)
                return
            except Exception as error:  # noqa: BLE001 - any failure of the internals path: use the public one
                warnings.warn(f"bound launch of {self._kernel.__name__} failed ({type(error).__name__}: {error}); "
                              "using Taichi's public call path from now on", RuntimeWarning, stacklevel=3)
                self._bound = None
        args = self._args
        for position, value in zip(self._varying, values):
            args[position] = value
        self._kernel(*args)

    def _launch_bound(self, values) -> None:
        program, primal, key, (fixed, fixed_ints) = self._bound
        # As Taichi's own path does on every launch: the compiled kernel and a
        # fresh launch context. Reusing either across launches was seen to
        # crash, rarely, after many other kernels had compiled in the process;
        # what this skips is only the per-argument inspection.
        taichi_kernel = primal.compiled_kernels[key]
        context = taichi_kernel.make_launch_context()
        set_array, set_int = context.set_arg_external_array_with_shape, context.set_arg_int
        for index, pointer, nbytes, shape in fixed:  # addresses and shapes worked out at binding
            set_array(index, pointer, nbytes, shape, 0)
        for index, value in fixed_ints:
            set_int(index, value)
        for position, value in zip(self._varying, values):
            if isinstance(value, torch.Tensor):
                set_array((position,), value.data_ptr(), value.element_size() * value.numel(), list(value.shape), 0)
            else:
                set_int((position,), int(value))
        compiled = program.compile_kernel(program.config(), program.get_device_caps(), taichi_kernel)
        program.launch_kernel(compiled, context)


def _taichi_version() -> tuple[int, ...]:
    import taichi as ti

    return tuple(ti.__version__)


@functools.lru_cache(maxsize=None)
def bound_path_works() -> bool:
    """Whether bound launches may be used in this process: the pinned Taichi version, and a probe
    kernel launched through the bound path writes exactly what the public path writes."""
    try:
        if _taichi_version() != BOUND_TAICHI_VERSION:
            return False
        import taichi as ti
        from taichi.lang import impl

        if impl.current_cfg().arch not in (ti.cpu, ti.x64, ti.arm64):
            return False  # the probe runs on CPU tensors; other backends bind through the same calls
        from piloc.sim.kernels import launch_probe

        out_plain, out_bound = torch.zeros(64, dtype=torch.int32), torch.zeros(64, dtype=torch.int32)
        source = torch.arange(64, dtype=torch.int32) * 7
        probe = launch_probe()
        probe(out_plain, source, 3)
        bound = _bind(probe, [out_bound, source, 0], (2,))
        if bound is None:
            return False
        kernel = object.__new__(BoundKernel)
        kernel._kernel, kernel._args, kernel._varying, kernel._bound = probe, [out_bound, source, 0], (2,), bound
        kernel._launch_bound((3,))
        return bool(torch.equal(out_plain, out_bound))
    except Exception:  # noqa: BLE001 - any surprise in Taichi's internals means: do not bind
        return False


def _signature(value):
    if isinstance(value, torch.Tensor):
        return ("tensor", value.dtype, tuple(value.shape), value.device.type)
    return ("int",)


def _bind(kernel, args, varying):
    """(program, Taichi's kernel object, its compiled-kernel key, (the fixed tensors' positions,
    addresses, byte sizes and shapes; the fixed ints' positions and values)), or None where
    binding does not apply."""
    try:
        import taichi as ti
        from taichi.lang import impl

        arch = impl.current_cfg().arch
        on_cuda = arch == ti.cuda
        if arch not in (ti.cpu, ti.x64, ti.arm64) and not on_cuda:
            return None
        for value in args:
            if isinstance(value, torch.Tensor):
                if value.device.type != ("cuda" if on_cuda else "cpu") or not value.is_contiguous():
                    return None
                if value.requires_grad:
                    return None
            elif not isinstance(value, int):
                return None
        primal = kernel._primal
        key = primal.ensure_compiled(*args)
        program = impl.get_runtime().prog
        program.compile_kernel(program.config(), program.get_device_caps(), primal.compiled_kernels[key])  # now
        varying = set(varying)
        fixed = [((position,), value.data_ptr(), value.element_size() * value.numel(), list(value.shape))
                 for position, value in enumerate(args)
                 if isinstance(value, torch.Tensor) and position not in varying]
        fixed_ints = [((position,), value) for position, value in enumerate(args)
                      if not isinstance(value, torch.Tensor) and position not in varying]
        return program, primal, key, (fixed, fixed_ints)
    except (AttributeError, KeyError, TypeError, ImportError):
        # Another Taichi version: its internals differ, so use the public path.
        return None
