#!/usr/bin/env bash
# The main job on defaults (creates/reuses the venv first): python -m lerobot_eam.pipeline
source "$(dirname "$0")/_venv.sh"
cd "$ROOT"
exec python -m lerobot_eam.pipeline "$@"
