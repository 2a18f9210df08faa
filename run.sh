#!/usr/bin/env bash
# Set up everything piloc needs on a fresh machine, then run one job.
#
#   bash run.sh main   # the main job: the paper comparison on the shipped maps and policy
#   bash run.sh test   # the whole test suite
#   bash run.sh install  # set up only
#
# The virtual environment goes to .venv (or $PILOC_VENV) and is reused.
set -euo pipefail
cd "$(dirname "$0")"
job="${1:-main}"
shift || true

venv="${PILOC_VENV:-.venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
python="$venv/bin/python"
export TI_SKIP_VERSION_CHECK=ON

# A bare "torch" requirement pulls a multi-GB CUDA build; put the CPU build in first.
if ! "$python" -c "import torch" >/dev/null 2>&1; then
    "$python" -m pip install --quiet "torch==2.13.0"
fi
stamp="$venv/.piloc-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ examples/piloc-gossip/pyproject.toml -nt "$stamp" ]; then
    "$python" -m pip install --quiet -e ".[dev,ray]" -e examples/piloc-gossip
    touch "$stamp"
fi

case "$job" in
    main) exec "$venv/bin/piloc" main "$@" ;;
    install) echo "piloc is installed in $venv" ;;
    # One pytest worker per core (pytest-xdist); PILOC_TEST_WORKERS=0 runs in this process.
    test) exec "$python" -m pytest -q -n "${PILOC_TEST_WORKERS:-auto}" "$@" ;;
    *) echo "usage: bash run.sh main|test|install [extra arguments]" >&2; exit 2 ;;
esac
