"""Collection and crash rules for the suite.

``test_sim_launch.py`` exercises the opt-in bound launch path
(``PILOC_BOUND_LAUNCH=1``, :mod:`piloc.sim.launch`), which is known to
segfault, rarely, in a process that has compiled many world shapes; a
segfault takes the whole pytest worker with it. So the suite does not
collect that module into its workers: ``test_sim_launch_process.py`` runs
it with pytest in a fresh child process and asserts that all of it passed.
Naming the file on the command line still runs it in-process
(``bash run.sh test tests/test_sim_launch.py``); ``PILOC_LAUNCH_TESTS_HERE=1``
collects it with the rest, as the child does.

**A test whose pytest-xdist worker crashes runs once more, in a fresh
worker.** Taichi 1.7.4 has segfaulted inside a kernel launch, rarely (about
one suite run in four on the 2-core CI machine), on the default launch path
too, always in a worker that had compiled many kernels for other tests'
world shapes, and never in the crashed test run again alone. Only a crash
of the worker process is retried, never a failed assertion or error, and
only once: a test that crashes its fresh worker too fails. The end of the
run lists every test that was retried, so a crash never goes unseen.
"""

import os

import pytest

collect_ignore = [] if os.environ.get("PILOC_LAUNCH_TESTS_HERE") == "1" else ["test_sim_launch.py"]

#: Node ids of tests whose worker crashed once and that were sent to a fresh worker.
_retried_after_crash: list[str] = []


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook: absent when xdist is not installed
def pytest_handlecrashitem(crashitem, report, sched):
    """pytest-xdist's hook for a test whose worker died: run it again once (module doc)."""
    if crashitem in _retried_after_crash:
        return None  # the second crash: the report stays a failure
    _retried_after_crash.append(crashitem)
    sched.mark_test_pending(crashitem)
    report.outcome = "rerun"
    return True


def pytest_report_teststatus(report):
    if report.outcome == "rerun":
        return "retried after a worker crash", "R", ("RETRIED AFTER A WORKER CRASH", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter):
    if _retried_after_crash:
        terminalreporter.section("tests retried after their pytest-xdist worker crashed", sep="=", yellow=True)
        for nodeid in _retried_after_crash:
            terminalreporter.line(f"{nodeid}: its worker crashed; it ran again in a fresh worker (its result above)")
