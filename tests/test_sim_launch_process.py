"""The bound-launch tests (``test_sim_launch.py``) in a process of their own (see ``conftest.py`` for why)."""

import os
import re
import subprocess
import sys
from pathlib import Path

LAUNCH_TESTS = Path(__file__).with_name("test_sim_launch.py")


def test_the_launch_tests_all_pass_in_their_own_process():
    env = {**os.environ, "PILOC_LAUNCH_TESTS_HERE": "1", "TI_SKIP_VERSION_CHECK": "ON"}
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                             str(LAUNCH_TESTS)], capture_output=True, text=True, timeout=900, env=env,
                            cwd=LAUNCH_TESTS.parent.parent)
    output = result.stdout + result.stderr
    expected = len(re.findall(r"^def test_", LAUNCH_TESTS.read_text(), flags=re.M))
    assert result.returncode == 0, output
    assert re.search(rf"\b{expected} passed\b", output) and "skipped" not in output, output
