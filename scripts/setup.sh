#!/usr/bin/env bash
# Create .venv (if missing) and install requirements-dev.txt into it (only when
# the requirement files changed since the last install). Idempotent; used by
# scripts/test.sh, scripts/demo.sh and .ci/run. Override the interpreter with
# PYTHON=/path/to/python3.11 (bpy 5.0.1 wheels exist for CPython 3.11 only);
# DATAPOSE_VENV and DATAPOSE_REQUIREMENTS pick another venv and requirements
# file (CI: .venv-lts with requirements-lts.txt, Blender 4.2 LTS).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/${DATAPOSE_VENV:-.venv}"
REQUIREMENTS="$ROOT/${DATAPOSE_REQUIREMENTS:-requirements-dev.txt}"
STAMP="$VENV/.datapose-requirements.sha256"

if [ ! -x "$VENV/bin/python" ]; then
    PY="${PYTHON:-}"
    if [ -z "$PY" ]; then
        if command -v python3.11 >/dev/null 2>&1; then PY=python3.11; else PY=python3; fi
    fi
    if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
        echo "error: $PY is Python $("$PY" -c 'import platform; print(platform.python_version())'); bpy needs CPython 3.11 here (set PYTHON=...)" >&2
        exit 1
    fi
    echo "setup: creating $VENV with $PY" >&2
    "$PY" -m venv "$VENV"
fi

want="$(cat "$ROOT/requirements.txt" "$REQUIREMENTS" | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$want" ]; then
    echo "setup: installing $(basename "$REQUIREMENTS") into $(basename "$VENV")" >&2
    "$VENV/bin/python" -m pip install --disable-pip-version-check -q -r "$REQUIREMENTS"
    echo "$want" > "$STAMP"
fi
# Byte-compile the core, as pip does for an installed package: with PYTHONDONTWRITEBYTECODE set
# (this workplace's machines set it) every `python -m core` compiled it again, 0.15 s of each process.
"$VENV/bin/python" -m compileall -q "$ROOT/core" >/dev/null
