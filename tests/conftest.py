"""Collection and crash rules for the suite.

``test_sim_launch.py`` exercises the opt-in bound launch path
(``PILOC_BOUND_LAUNCH=1``, :mod:`piloc.sim.launch`), which was seen to
segfault, rarely, in a process that had compiled many world shapes; a
segfault takes the whole pytest worker with it. So the suite does not
collect that module into its workers: ``test_sim_launch_process.py`` runs
it with pytest in a fresh child process and asserts that all of it passed.
Naming the file on the command line still runs it in-process
(``bash run.sh test tests/test_sim_launch.py``); ``PILOC_LAUNCH_TESTS_HERE=1``
collects it with the rest, as the child does.

**A test whose pytest-xdist worker crashes runs once more, alone, in a
fresh process.** Taichi 1.7.4 segfaulted inside a kernel launch in about
one suite run in four on the 2-core CI machine, always in a worker that had
compiled kernels for many other tests' world shapes; the test never
crashed again run alone. A likely cause was found on 2026-12-22: the
sensing kernel read the row before its line-of-sight tables (index -1)
whenever a target stood in the square around an agent but outside its
view, because Taichi's ``and`` evaluates both sides; under Taichi's bounds
checks (``TI_DEBUG=1``) 70 of 172 simulator tests failed on it. Fixed, and
``tests/test_kernel_bounds.py`` runs real commands under those checks.
Whether it was the only cause, runs without retries will tell. (Taichi's
limit of 512 SNode trees a process, ``tests/test_sim_backend.py``, was not
it: a suite worker builds 13-20 world shapes.) Handing the test
back to xdist's scheduler is not "alone": a retried test once went to
another long-lived worker and crashed that one too. So the controller runs
it itself with ``python -m pytest NODEID`` in a new process (no xdist, no
other test) and reports that run's outcome, its output attached when it
fails. Only a crash of the worker process is retried, never a failed
assertion or error, and only once. The end of the run lists every test
that was retried, so a crash never goes unseen.
"""

import os
import subprocess
import sys

import pytest

collect_ignore = [] if os.environ.get("PILOC_LAUNCH_TESTS_HERE") == "1" else ["test_sim_launch.py"]

#: Node ids of tests whose worker crashed and that ran again alone.
_retried_after_crash: list[str] = []


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook: absent when xdist is not installed
def pytest_handlecrashitem(crashitem, report, sched):
    """pytest-xdist's hook for a test whose worker died: run it again, alone, in a fresh process (module doc)."""
    _retried_after_crash.append(crashitem)
    # Not an xdist worker: drop the variables that would say it is (a suite run inside a worker passes them on).
    environment = {key: value for key, value in os.environ.items() if not key.startswith("PYTEST_XDIST")}
    alone = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-p", "no:cacheprovider",
                            crashitem], cwd=sched.config.rootpath, capture_output=True, text=True, env=environment)
    report.when = "call"
    if alone.returncode == 0:
        report.outcome, report.longrepr = "passed", None
    else:
        report.outcome = "failed"
        report.longrepr = (f"{report.longrepr}\n\nRun again alone in a fresh process, it failed too "
                           f"(exit code {alone.returncode}):\n{alone.stdout[-6000:]}{alone.stderr[-3000:]}")
    return True


def pytest_report_teststatus(report):
    if report.nodeid in _retried_after_crash and report.when == "call" and report.outcome == "passed":
        # Counted as passed, shown as R, and listed at the end.
        return "passed", "R", ("PASSED ALONE AFTER A WORKER CRASH", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter):
    if _retried_after_crash:
        terminalreporter.section("tests retried after their pytest-xdist worker crashed", sep="=", yellow=True)
        for nodeid in _retried_after_crash:
            terminalreporter.line(f"{nodeid}: its worker crashed; it ran again alone in a fresh process "
                                  "(its result above)")
