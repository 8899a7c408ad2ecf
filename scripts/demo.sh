#!/usr/bin/env bash
# The main job: DataPose in headless Blender (bpy from .venv) on Rigify's human
# metarig — reference CMU 115_02, hand/foot targets from CMU 115_10 at 7
# keyframes, generate. Writes out/demo/: demo.blend, keyframe_FF.png previews,
# report.txt / report.json. Extra arguments go to scripts/demo_blender.py.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="$ROOT/../shared/data/cmu"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
if [ ! -d "$DATA" ]; then
    echo "error: motion data not found at $DATA (../shared beside the checkout)" >&2
    exit 1
fi

exec "$ROOT/.venv/bin/python" scripts/demo_blender.py --out out/demo "$@"
