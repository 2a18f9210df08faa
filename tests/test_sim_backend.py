"""Taichi's SNode-tree limit: piloc's lookup tables share fields, and passing the limit is an error, not a crash.

Each test runs its body in a child process of its own, so the count of
SNode trees it reads is that body's alone and not what earlier tests in
this worker allocated.
"""

import os
import subprocess
import sys
import textwrap

from piloc.sim.backend import SNODE_TREE_LIMIT


def run_child(body: str, timeout: float = 600) -> subprocess.CompletedProcess:
    source = "import os\nos.environ['TI_SKIP_VERSION_CHECK'] = 'ON'\n" + textwrap.dedent(body)
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON"}
    return subprocess.run([sys.executable, "-c", source], capture_output=True, text=True, timeout=timeout, env=env)


def test_constant_field_refuses_the_one_tree_that_would_crash_taichi():
    # Up to the limit every table gets its field; the next is refused with an
    # error. The child then allocates that field anyway, by hand, and Taichi
    # kills the process: the limit is Taichi's, measured, not a guess. Should
    # a Taichi upgrade raise instead, this test says the guard's reason is gone.
    result = run_child("""
        import numpy as np
        from piloc.sim.backend import SNODE_TREE_LIMIT, constant_field, snode_trees, start_taichi
        import taichi as ti
        start_taichi("cpu", threads=1)
        fields = [constant_field(np.full(3, k, dtype=np.int32), ti.i32) for k in range(SNODE_TREE_LIMIT)]
        assert snode_trees() == SNODE_TREE_LIMIT
        assert [int(f[2]) for f in fields[:3]] == [0, 1, 2] and int(fields[-1][0]) == SNODE_TREE_LIMIT - 1
        assert constant_field(np.full(3, 7, dtype=np.int32), ti.i32) is fields[7]  # known content: no new tree
        try:
            constant_field(np.full(3, -1, dtype=np.int32), ti.i32)
        except RuntimeError as error:
            print("refused:", error, flush=True)
        assert snode_trees() == SNODE_TREE_LIMIT
        field = ti.field(ti.i32, shape=3)
        field.from_numpy(np.full(3, -1, dtype=np.int32))
        print("survived", int(field[0]), flush=True)
    """)
    assert f"refused: this process holds {SNODE_TREE_LIMIT} Taichi SNode trees, Taichi's limit" in result.stdout, \
        result.stdout[-1000:] + result.stderr[-3000:]
    assert "run the rest in a new one" in result.stdout
    assert "survived" not in result.stdout
    assert result.returncode == -11, (result.returncode, result.stderr[-2000:])


def test_constant_field_shares_equal_tables_and_keeps_distinct_ones_apart():
    result = run_child("""
        import numpy as np
        from piloc.sim.backend import constant_field, snode_trees, start_taichi
        import taichi as ti
        start_taichi("cpu", threads=1)
        table = np.arange(6, dtype=np.int32).reshape(2, 3)
        first = constant_field(table, ti.i32)
        before = snode_trees()
        assert constant_field(table.copy(), ti.i32) is first and snode_trees() == before
        other_shape = constant_field(table.reshape(3, 2), ti.i32)
        other_dtype = constant_field(table.astype(np.uint8), ti.u8)
        other_values = constant_field(table + 1, ti.i32)
        assert len({id(first), id(other_shape), id(other_dtype), id(other_values)}) == 4
        assert snode_trees() == before + 3
        assert other_shape.shape == (3, 2) and int(other_values[1, 2]) == 6 and int(first[1, 2]) == 5
        print("ok")
    """)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr[-3000:]


def test_worlds_differing_in_shape_but_not_in_sight_add_no_trees():
    n_shapes = 3
    # Before the tables were shared, every shape took five trees, so the
    # 103rd shape built in one process (a sweep over world sizes) crashed it.
    result = run_child(f"""
        import numpy as np, torch
        from piloc.sim.backend import snode_trees, start_taichi
        from piloc.sim.config import WorldConfig
        from piloc.sim.simulator import Simulator
        start_taichi("cpu", threads=1)
        counts = []
        for k in range({n_shapes}):
            size = 10 + 2 * k
            maps = np.ones((1, size, size), dtype=bool)
            world = WorldConfig(map_size=size, n_agents=2 + k % 2, n_targets=1 + k, max_steps=20)
            sim = Simulator(world, maps, batch_size=2, threads=1)
            sim.reset(torch.ones(2, dtype=torch.uint8))
            sim.step_in_range(torch.zeros((2, world.n_agents), dtype=torch.int32), torch.ones(2, dtype=torch.uint8), 5.0)
            counts.append(snode_trees())
        print("trees", *counts)
    """)
    assert result.returncode == 0, result.stderr[-3000:]
    counts = [int(word) for word in result.stdout.split("trees", 1)[1].split()]
    assert len(counts) == n_shapes and counts[0] > 0
    assert counts == [counts[0]] * n_shapes, counts
