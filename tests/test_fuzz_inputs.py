"""A seeded fuzz over configs, actions and map arrays: every refusal is a clear error from piloc.

"Clear" means three things, checked for each failing case: the error is a
``ValueError`` (``ConfigError`` and ``MapError`` are ones), it is raised by
piloc's own code (the innermost frame is in ``piloc/`` or ``plugins/``, not
in omegaconf, numpy, torch or Taichi), and its message names the input
(the config key, "action" or "map"). A crash would end the test process.
The generator is seeded, so a failure reproduces; the case is in the message.
"""

import traceback

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from piloc.config import load_config, train_config, world_config
from piloc.env.build import make_env
from piloc.eval.config import eval_config
from piloc.sim.config import WorldConfig

# Override values of every kind a typo or a wrong unit gives.
VALUES = ("-3", "0", "1", "2.5", "-0.5", "100", "99999999999", "1e30", "nan", "inf", "-inf", "abc", "null",
          "[1,2]", "true", "{a: 1}", "''")
SHAPES = ((2, 2), (2,), (2, 3), (3, 2), (), (2, 2, 1), (0, 2), (4,))


def assert_clear(error: BaseException, names: tuple[str, ...], case: str) -> None:
    frame = traceback.extract_tb(error.__traceback__)[-1]
    where = f"{case}: {type(error).__name__} at {frame.filename}:{frame.lineno}: {error}"
    assert isinstance(error, ValueError), where
    assert "/piloc/" in frame.filename or "/plugins/" in frame.filename, where
    assert any(name in str(error).lower() for name in names), where


def config_keys() -> list[str]:
    def leaves(node, prefix=""):
        for key, value in node.items():
            if OmegaConf.is_dict(value):
                yield from leaves(value, f"{prefix}{key}.")
            elif key != "defaults":
                yield f"{prefix}{key}"

    return [key for key in leaves(load_config("piloc")) if not key.startswith(("plugins", "name", "description"))]


def room(size: int = 12) -> np.ndarray:
    grid = np.zeros((size, size), dtype=bool)
    grid[1:-1, 1:-1] = True
    return grid


def test_fuzzed_config_overrides_build_or_name_the_key():
    rng = np.random.default_rng(2026)
    keys = config_keys()
    assert len(keys) > 100, "the whole config tree is fuzzed"
    refused = 0
    for _ in range(60):
        key, value = keys[rng.integers(len(keys))], VALUES[rng.integers(len(VALUES))]
        override = f"{key}={value}"
        try:
            config = load_config("piloc", [override])
            world_config(config), train_config(config), eval_config(config)
            if key.startswith(("world.", "comm.", "rewards.", "maps.", "fallback.")):
                env = make_env(config, 1)
                env.reset(seed=0)
                env.step(np.zeros((1, env.n_agents), dtype=np.int64))
        except Exception as error:  # noqa: BLE001 - every failure is judged by assert_clear
            refused += 1
            assert_clear(error, (key.split(".")[-1],), override)
    assert refused > 20, "most fuzzed values are wrong; a fuzz that refuses nothing is not testing"


def random_actions(rng):
    kind, shape = rng.integers(7), SHAPES[rng.integers(len(SHAPES))]
    if kind == 6:
        # Valid moves in every integer form a user may pass: the env must step on all of them.
        actions = rng.integers(0, 4, size=(2, 2))
        return [actions, actions.astype(np.uint8), torch.from_numpy(actions).to(torch.int16),
                actions.tolist()][rng.integers(4)], "valid"
    if kind == 0:
        dtype = (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8, torch.uint16, torch.bool,
                 torch.float32, torch.float64, torch.complex64)[rng.integers(10)]
        return torch.from_numpy(rng.integers(-5, 9, size=shape)).to(dtype), f"torch {dtype} {shape}"
    if kind == 1:
        dtype = (np.int8, np.int64, np.uint16, np.uint64, np.float32, np.bool_, object, np.str_)[rng.integers(8)]
        return rng.integers(0, 9, size=shape).astype(dtype), f"numpy {dtype} {shape}"
    if kind == 2:
        return rng.integers(-1, 5, size=shape).tolist(), f"list {shape}"
    if kind == 3:
        value = (None, "up", 1.5, float("nan"), b"x", {"a": 1}, [[0, "a"], [1, 2]], [[0], [1, 2]])[rng.integers(8)]
        return value, repr(value)
    actions = rng.integers(0, 4, size=(2, 2)).astype(float)
    actions[0, 0] = (np.nan, np.inf, 0.5, 1.0)[rng.integers(4)]
    return actions, f"floats {actions.tolist()}"


def test_fuzzed_actions_step_or_are_refused_naming_the_actions():
    env = make_env(load_config("piloc"), 2, world=WorldConfig(map_size=12, n_targets=2), maps=room()[None])
    env.reset(seed=0)
    rng = np.random.default_rng(7)
    stepped = refused = 0
    for _ in range(1000):
        actions, case = random_actions(rng)
        try:
            env.step(actions)
            stepped += 1
        except Exception as error:  # noqa: BLE001 - every failure is judged by assert_clear
            refused += 1
            assert_clear(error, ("action",), case)
    assert stepped > 100 and refused > 500


def random_maps(rng):
    kind, n = rng.integers(7), int(rng.integers(1, 16))
    if kind == 0:
        return rng.random((int(rng.integers(1, 3)), n, n)) < 0.7, f"random bool {n}x{n}"
    if kind == 1:
        return rng.integers(0, 3, size=(1, n, n)), f"ints 0..2 {n}x{n}"
    if kind == 2:
        grids = room().astype(float)[None]
        grids[0, 3, 3] = (np.nan, 0.5, np.inf, 2.0)[rng.integers(4)]
        return grids, f"float map holding {grids[0, 3, 3]}"
    if kind == 3:
        return np.zeros((1, 12, 12), dtype=bool), "all blocked"
    if kind == 4:
        shape = ((12,), (12, 12), (1, 12, 13), (1, 1, 12, 12), (0, 12, 12))[rng.integers(5)]
        return rng.random(shape) < 0.9, f"shape {shape}"
    if kind == 5:
        return np.full((1, 12, 12), "a"), "strings"
    grids = np.zeros((1, 12, 12), dtype=bool)
    grids[0, 5, 5:5 + int(rng.integers(1, 4))] = True
    return grids, f"{int(grids.sum())} free cells"


@pytest.mark.parametrize("seed", [0, 1])
def test_fuzzed_map_arrays_build_or_are_refused_naming_the_map(seed):
    rng = np.random.default_rng(seed)
    config = load_config("piloc")
    refused = 0
    for _ in range(15):
        grids, case = random_maps(rng)
        size = int(np.shape(grids)[-1]) if np.ndim(grids) else 12
        try:
            env = make_env(config, 2, world=WorldConfig(map_size=max(size, 4), n_targets=2), maps=grids)
            env.reset(seed=int(rng.integers(1000)))
            env.step(np.zeros((2, 2), dtype=np.int64))
        except Exception as error:  # noqa: BLE001 - every failure is judged by assert_clear
            refused += 1
            assert_clear(error, ("map",), case)
    assert refused > 3
