# Sourced by the README's commands: create or reuse the project's Python 3.12 venv and install
# the package with everything it needs. Idempotent: a second run only checks.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
find_python312() {
  for cand in python3.12 "$(command -v pyenv >/dev/null 2>&1 && PYENV_VERSION="$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12' | tail -1)" pyenv which python3.12 2>/dev/null)" \
              "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
    [ -n "$cand" ] || continue
    if "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then echo "$cand"; return 0; fi
  done
  return 1
}
if [ ! -x "$VENV/bin/python" ]; then
  PY="$(find_python312)" || { echo "error: Python 3.12 not found (LeRobot 0.6.1 needs >= 3.12)" >&2; exit 1; }
  echo "[setup] creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
# The stamp hashes what the install depends on: pyproject.toml without its [tool.pytest.*] and
# [tool.ruff*] sections, so changing test or lint settings does not reinstall.
STAMP="$VENV/.installed-$(awk '/^\[/ { skip = ($0 ~ /^\[tool\.(pytest|ruff)/) } !skip' "$ROOT/pyproject.toml" | sha1sum | cut -c1-12)"
if [ ! -f "$STAMP" ]; then
  echo "[setup] installing lerobot_policy_eam and its dependencies (first run: a minute or a few)"
  # uv installs the same packages as pip from the same index, several times faster (it links
  # cached wheels instead of unpacking them again); pip does it when uv cannot be installed.
  # pip's configured constraints (`pip config get global.constraint`) apply to both. Bytecode is
  # compiled at install, as pip does: with PYTHONDONTWRITEBYTECODE set, a venv without .pyc files
  # recompiles torch and LeRobot in every process (~25 s instead of ~7 s to import the package).
  constraint="$("$VENV/bin/python" -m pip config get global.constraint 2>/dev/null || true)"
  if "$VENV/bin/python" -m pip install -q uv 2>/dev/null; then
    "$VENV/bin/python" -m uv pip install -q --compile-bytecode --python "$VENV/bin/python" ${constraint:+-c "$constraint"} -e "$ROOT[test]"
  else
    "$VENV/bin/python" -m pip install -q -e "$ROOT[test]"
  fi
  touch "$STAMP"
fi
# The repository's own modules too (an editable install is not compiled); a second run finds them
# up to date in a fraction of a second.
"$VENV/bin/python" -m compileall -q "$ROOT/lerobot_eam" "$ROOT/datasets_gen" "$ROOT/benchmarks" >/dev/null || true
export PATH="$VENV/bin:$PATH"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
export HF_HUB_OFFLINE=1
