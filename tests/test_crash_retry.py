"""The suite's crash rule (tests/conftest.py): a test whose xdist worker crashes runs once more, alone; nothing else does."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = '''
import os, signal, pathlib
MARK = pathlib.Path(__file__).with_name("crashed-once")

def test_crashes_the_first_time():
    if not MARK.exists():
        MARK.write_text("x")
        os.kill(os.getpid(), signal.SIGSEGV)

def test_always_crashes():
    os.kill(os.getpid(), signal.SIGSEGV)

def test_crashes_in_any_xdist_worker():
    if "PYTEST_XDIST_WORKER" in os.environ:
        os.kill(os.getpid(), signal.SIGSEGV)

FAILS = pathlib.Path(__file__).with_name("failures")

def test_fails_its_assertion():
    with FAILS.open("a") as handle:
        handle.write("x")
    assert False, "a plain failure"
'''


@pytest.fixture
def probe(tmp_path):
    shutil.copy(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_probe.py").write_text(PROBE)

    def run(*selected):
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "2", "-p", "no:cacheprovider",
                               *[f"test_probe.py::{name}" for name in selected]],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120)
        return done.returncode, done.stdout
    return run, tmp_path


def test_a_test_whose_worker_crashes_once_passes_on_its_second_run_and_is_listed(probe):
    run, _ = probe
    code, out = run("test_crashes_the_first_time")
    assert code == 0, out
    assert "1 passed" in out and "failed" not in out
    assert "test_probe.py::test_crashes_the_first_time: its worker crashed; it ran again alone" in out


def test_the_second_run_is_outside_every_xdist_worker(probe):
    """A retried test handed back to xdist could land on another worker that crashes too (2026-12-22)."""
    run, _ = probe
    code, out = run("test_crashes_in_any_xdist_worker")
    assert code == 0, out
    assert "1 passed" in out and "test_crashes_in_any_xdist_worker: its worker crashed; it ran again alone" in out


def test_a_test_that_crashes_again_alone_fails(probe):
    run, _ = probe
    code, out = run("test_always_crashes")
    assert code == 1, out
    assert "FAILED test_probe.py::test_always_crashes" in out
    assert "Run again alone in a fresh process, it failed too" in out
    assert "test_probe.py::test_always_crashes: its worker crashed; it ran again alone" in out


def test_a_failed_assertion_is_never_run_again(probe):
    run, folder = probe
    code, out = run("test_fails_its_assertion")
    assert code == 1, out
    assert (folder / "failures").read_text() == "x", "it ran once"
    assert "retried" not in out
