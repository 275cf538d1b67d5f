#!/usr/bin/env bash
# Runs the test suite (creates/reuses the venv first): every test, as CI does.
#   bash scripts/test.sh --quick   skips the tests marked `slow` (CLI runs, trainings, generated
#                                  datasets): the fast specifications, for iterating.
# Every other argument goes to pytest, e.g. `bash scripts/test.sh --quick tests/test_maps.py -x`.
source "$(dirname "$0")/_venv.sh"
cd "$ROOT"
args=()
for arg in "$@"; do
  if [ "$arg" = "--quick" ]; then args+=(-m "not slow"); else args+=("$arg"); fi
done
exec python -m pytest ${args[@]+"${args[@]}"}
