#!/usr/bin/env bash
# Runs the test suite (creates/reuses the venv first).
source "$(dirname "$0")/_venv.sh"
cd "$ROOT"
exec python -m pytest "$@"
