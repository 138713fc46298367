#!/usr/bin/env bash
# Create .venv in the repo root and install rlpack (editable) with its test extras (and Ray,
# so the distributed tests run; tests/test_distributed.py).
# Idempotent: re-installs only when pyproject.toml changed since the last install.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PYTHON --version)"
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.rlpack-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[setup] installing rlpack and its pinned dependencies into .venv"
  .venv/bin/python -m pip install --disable-pip-version-check -q -e ".[test,physics,viz,ray]" 2>&1 \
    | grep -v "is ignored: it is neither a file nor a directory" || true
  .venv/bin/python -c "import rlpack.envs, rlpack.transforms, torchrl" \
    || { echo "[setup] install failed" >&2; exit 1; }
  echo "$want" > "$stamp"
fi
