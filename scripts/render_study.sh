#!/usr/bin/env bash
# Render the study's three domains into datasets/study/ (the pilot and the `study` suite read them):
#   bash scripts/render_study.sh          (about 4 minutes on 2 CPU cores)
# tabletop (OCID layout) and textureless (BOP layout) keep their formats' 70/15/15 split rules, so 280 frames give
# test splits of 40 and 42 frames; transparent (repsam layout) is split 50/20/30 by scene: 48 test frames.
# Existing datasets are kept (delete a folder to render it again).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
OUT=${1:-datasets/study}
for d in textureless tabletop; do
  [ -f "$OUT/$d/metadata.json" ] || $PY -m backend.data.synthetic --domain "$d" --n 280 --seed 11 --out "$OUT/$d" --workers 2
done
[ -f "$OUT/transparent/metadata.json" ] || $PY -m backend.data.synthetic --domain transparent --n 160 --seed 11 \
  --splits 0.5,0.2,0.3 --out "$OUT/transparent" --workers 2
