#!/usr/bin/env bash
# Run the test suite on 2 cores (pytest-xdist). Extra arguments go to pytest,
# e.g. `bash scripts/test.sh -m "not blender"` or `bash scripts/test.sh tests/test_bvh.py`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m pytest -n 2 "$@"
