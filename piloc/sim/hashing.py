"""Counter-based random numbers shared by the kernels and the numpy reference.

Every random choice in the world is ``hash(env_seed, episode, step, stream)``
reduced modulo the number of choices. Nothing depends on thread count, batch
position or call order, which is what makes trajectories bit-for-bit
reproducible. The mixer is Chris Wellons' "lowbias32" integer finaliser,
chained over the four 32-bit keys.

A ``stream`` packs what the number is for and which entity draws it:
``purpose << 16 | entity``.
"""

from __future__ import annotations

MASK32 = 0xFFFFFFFF
GOLDEN32 = 0x9E3779B9

# Purposes of random draws (the high half of a stream).
PURPOSE_ENV_SEED = 1
PURPOSE_MAP = 2
PURPOSE_PLACE = 3
PURPOSE_TARGET_WALK = 4
PURPOSE_LINK_DROP = 5  # used by lossy communication plugins
PURPOSE_RANDOM_POLICY = 0x101  # the evaluator's uniform random policy
PURPOSE_POLICY_SAMPLE = 0x102  # the evaluator's draws from a checkpoint policy's distribution
PURPOSE_FAILURE_REPLAY = 0x103  # the trainer's choice of failed scenarios to replay
#: Purposes set aside for plugins: ``PLUGIN_PURPOSES.start`` to ``PLUGIN_PURPOSES.stop - 1``.
#: piloc itself never draws from them, so a plugin's random numbers never
#: coincide with the world's; two plugins should pick different ones (and
#: say which in their docs). 0x8000-0xFFFF: 32,768 purposes.
PLUGIN_PURPOSES = range(0x8000, 0x10000)


def plugin_purpose(index: int) -> int:
    """The ``index``-th purpose set aside for plugins (0 <= index < 32768)."""
    if not 0 <= index < len(PLUGIN_PURPOSES):
        raise ValueError(f"plugin purpose index {index} is out of range; allowed 0..{len(PLUGIN_PURPOSES) - 1}")
    return PLUGIN_PURPOSES[index]


def stream(purpose: int, entity: int = 0) -> int:
    """Pack a purpose and an entity index (< 65536) into one 32-bit key."""
    return ((purpose & 0xFFFF) << 16) | (entity & 0xFFFF)


def mix32(x: int) -> int:
    """One round of the lowbias32 finaliser on a Python int, as uint32."""
    x &= MASK32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & MASK32
    x ^= x >> 15
    x = (x * 0x846CA68B) & MASK32
    x ^= x >> 16
    return x


def hash4(a: int, b: int, c: int, d: int) -> int:
    """Hash four 32-bit keys into one uniformly distributed uint32."""
    h = mix32((a + GOLDEN32) & MASK32)
    h = mix32(h ^ (b & MASK32))
    h = mix32(h ^ (c & MASK32))
    return mix32(h ^ (d & MASK32))


def env_seed(seed: int, env_index: int) -> int:
    """The per-environment seed that ``reset(seed=int)`` gives environment ``env_index``.

    Passing explicit per-environment seeds instead makes an environment's
    trajectory independent of where it sits in the batch.
    """
    return hash4(seed & MASK32, (seed >> 32) & MASK32, env_index, stream(PURPOSE_ENV_SEED))


def to_int32(x: int) -> int:
    """Reinterpret a uint32 as the int32 with the same bits (torch has no uint32 math)."""
    x &= MASK32
    return x - (1 << 32) if x >= (1 << 31) else x


def mix32_tensor(x):
    """``mix32`` on an int64 torch tensor holding uint32 values (for plugins' batched draws)."""
    x = x & MASK32
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & MASK32
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & MASK32
    return x ^ (x >> 16)


def hash4_tensor(a, b, c, d):
    """``hash4`` elementwise on broadcastable int64 torch tensors (or ints); int64 result in [0, 2**32)."""
    h = mix32_tensor(a + GOLDEN32)
    h = mix32_tensor(h ^ (b & MASK32))
    h = mix32_tensor(h ^ (c & MASK32))
    return mix32_tensor(h ^ (d & MASK32))


def uniform_tensor(a, b, c, d):
    """float64 uniform in [0, 1) from ``hash4_tensor``."""
    return hash4_tensor(a, b, c, d).to(dtype=__import__("torch").float64) / float(1 << 32)
