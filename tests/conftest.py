"""Collection rules for the suite.

``test_sim_launch.py`` exercises the opt-in bound launch path
(``PILOC_BOUND_LAUNCH=1``, :mod:`piloc.sim.launch`), which is known to
segfault, rarely, in a process that has compiled many world shapes; a
segfault takes the whole pytest worker with it. So the suite does not
collect that module into its workers: ``test_sim_launch_process.py`` runs
it with pytest in a fresh child process and asserts that all of it passed.
Naming the file on the command line still runs it in-process
(``bash run.sh test tests/test_sim_launch.py``); ``PILOC_LAUNCH_TESTS_HERE=1``
collects it with the rest, as the child does.
"""

import os

collect_ignore = [] if os.environ.get("PILOC_LAUNCH_TESTS_HERE") == "1" else ["test_sim_launch.py"]
