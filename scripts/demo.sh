#!/usr/bin/env bash
# The main job: retarget CMU 115_02 (pick up a box) onto the CC base rig of
# CMU 03_01 and print what the core sees in the result. Output in out/demo/.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="$ROOT/../shared/data/cmu"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
if [ ! -d "$DATA" ]; then
    echo "error: motion data not found at $DATA (../shared beside the checkout)" >&2
    exit 1
fi

PY="$ROOT/.venv/bin/python"
OUT="out/demo/retarget_115_02_on_ccbase.bvh"
mkdir -p "$(dirname "$OUT")"
"$PY" -m core retarget "$DATA/cmu_115_02_pickup_box_bend_waist_30fps.bvh" \
    --character "$DATA/cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh" \
    --out "$OUT"
"$PY" -m core inspect "$OUT"
echo "demo: wrote $ROOT/$OUT" >&2
