#!/usr/bin/env bash
# Regenerate tests/data/regress: the raw recordings, three small models and the golden that
# tests/test_regress.py checks. Everything comes from the simulator with fixed seeds, through
# the real rig, recorder and trainers (about a minute on two cores).
#
# After an intended change of the pipeline, re-record the golden only (the raw files and
# models stay): see tests/data/README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-.venv/bin/python}
pbdlab() { "$PY" -m services.cli "$@"; }
D=tests/data/regress
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
rm -rf "$D"
mkdir -p "$D/raw" "$D/models"

# Bottle (ch. 4): two setups × two trials; the model is trained on all four, one trial is kept.
pbdlab collect bottle --out "$tmp/bottle" --setups b3c2,b1c3 --trials 2 --speed max
pbdlab align "$tmp/bottle" --out "$tmp/aligned" --jobs 1
pbdlab train bottle "$tmp/aligned" --out "$D/models/bottle" --no-cv --jobs 1
rm -f "$D"/models/bottle/report/*.png  # the figures are not needed here
cp "$tmp/bottle/b3c2_t2.raw.mcap" "$D/raw/"

# A robot run of that model opening b1 (four cycles), recorded.
pbdlab run bottle --model "$D/models/bottle" --bottle b1 --listen tcp/127.0.0.1:0 \
    --out "$D/raw/run_b1.mcap"

# Boxes (ch. 5): two trials of each primitive, 6 states; one trial is kept.
pbdlab collect boxes --out "$tmp/boxes" --trials 2 --speed max
pbdlab train boxes "$tmp/boxes" --out "$D/models/boxes" --states 6 --no-cv
cp "$tmp/boxes/box_small_t1.raw.mcap" "$D/raw/"

# Grasp (ch. 3): the 5 cm ball, 200 candidate poses, 4 Gaussians.
pbdlab sim grasps --object sphere --out "$tmp/sphere.data" --n 200 --seed 3 --jobs 1
pbdlab train grasp --data "$tmp/sphere.data" --out "$D/models/grasp" --components 4

# The golden: what replay, recording, alignment and the three models make of the files.
pbdlab regress record "$D/golden" --raw "$D"/raw/*.mcap \
    --model "$D/models/bottle" --model "$D/models/grasp" --model "$D/models/boxes"
du -sh "$D"
