"""Every Taichi kernel stays inside its arrays: real commands under Taichi's bounds checks.

``TI_DEBUG=1`` compiles kernels with a check on every field and ndarray
access; an access out of bounds raises instead of reading or writing
memory that is not the array's (which in a release build may go unseen, or
kill the process later somewhere else). The commands here reach every
kernel family: the step kernels (sensing, finding targets, merges, every
comm strategy), the egocentric model's view kernels and plan hint, the
planner's search (Frontier, the hybrid fallback), the omniscient
reference, and a short training run.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

POLICY = Path(__file__).parent.parent / "piloc" / "policies" / "piloc.pt"

COMMANDS = [
    ["eval", "piloc", "--policy", "checkpoint", "--checkpoint", str(POLICY), "--fallback", "hybrid",
     "--scenarios", "3", "--out", "hybrid"],
    ["eval", "piloc", "--policy", "frontier", "--scenarios", "3", "--out", "frontier", "comm=component"],
    ["eval", "piloc", "--policy", "random", "--scenarios", "3", "--out", "lossy", "comm=lossy"],
    ["eval", "piloc", "--policy", "random", "--scenarios", "3", "--out", "global", "comm=global", "--agents", "3"],
    ["eval", "piloc", "--policy", "omniscient", "--scenarios", "3", "--out", "omniscient"],
    ["train", "piloc", "train=tiny", "--run-dir", "run", "train.total_env_steps=256", "train.progress=false"],
]


def test_the_commands_touch_no_array_out_of_bounds_under_taichis_checks(tmp_path):
    source = textwrap.dedent(f"""
        import sys
        import taichi as ti
        from piloc.cli import main
        for command in {COMMANDS!r}:
            code = main(command)
            print("exit", code, *command[:3], flush=True)
            if code != 0:
                sys.exit(1)
        assert ti.lang.impl.current_cfg().debug, "TI_DEBUG=1 did not reach ti.init"
        print("all clean")
    """)
    env = {**os.environ, "TI_DEBUG": "1", "TI_SKIP_VERSION_CHECK": "ON"}
    result = subprocess.run([sys.executable, "-c", source], capture_output=True, text=True, timeout=900, env=env,
                            cwd=tmp_path)
    # Taichi's debug build also reports every wrapping u32 multiply of the
    # counter-based hash (intended); what fails a command is an access check.
    assert result.returncode == 0 and "all clean" in result.stdout, \
        result.stdout[-2000:] + "\n" + result.stderr[-4000:]
    assert result.stdout.count("exit 0") == len(COMMANDS)
