#!/usr/bin/env bash
# Re-derive everything that depends on the shipped sam-tiny weights, in order, after they change:
#   bash scripts/refresh_shipped.sh            (52 minutes on 2 CPU cores for step 19300 at the 384 px input)
# 1. the shipped LoRA / RepSAM adapters and their SUMMARY.json (scripts/train_shipped_adapters.py)
# 2. the calibrated layer-wise domain CKA reports, plot and per-target regimes plans (bench/results/cka/,
#    docs/images/cka_sam_tiny.png); 15 minutes on 2 cores
# 3. bench/bench_sam_tiny.py (quality at 640x480) and the model card written from it
# 4. docs/results.md and README's results block (scripts/readme_tables.py; tables of other weights are marked STALE)
# Each step writes its files atomically; rerun the script after an interruption.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
DOMAINS="tabletop transparent clutter bin sequence textureless"
for d in natural $DOMAINS; do
  [ -f "datasets/synth/$d/metadata.json" ] || $PY -m backend.data.synthetic --domain "$d" --n 40 --out "datasets/synth/$d" --seed 0
done
$PY scripts/train_shipped_adapters.py --steps "${ADAPTER_STEPS:-250}" --threads 2
# the calibrated CKA: 10 independent seeds of 8 images per set need 160 source and 80 target frames per domain
# (a second natural set, natural-b, is the no-shift check: it must come out "no measurable shift")
[ -f datasets/cka/natural/metadata.json ] || $PY -m backend.data.synthetic --domain natural --n 160 --out datasets/cka/natural --seed 7
for d in $DOMAINS; do
  [ -f "datasets/cka/$d/metadata.json" ] || $PY -m backend.data.synthetic --domain "$d" --n 80 --out "datasets/cka/$d" --seed 7
done
[ -f datasets/cka/natural-b/metadata.json ] || $PY -m backend.data.synthetic --domain natural --n 80 --out datasets/cka/natural-b --seed 8
$PY -m backend.analysis --model sam-tiny --source datasets/cka/natural \
  --target $(for d in $DOMAINS natural-b; do printf 'datasets/cka/%s ' "$d"; done) \
  --seeds 10 --n-images 8 --out bench/results/cka/ --no-progress
cp bench/results/cka/sam-tiny__natural.png docs/images/cka_sam_tiny.png
$PY bench/bench_sam_tiny.py
$PY scripts/write_model_card.py
$PY scripts/readme_tables.py
