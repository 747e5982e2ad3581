#!/bin/bash
# A third pre-training set (phase 8 on): 16 sequences whose rendering knobs the first two sets
# left at their defaults vary here — motion blur (exposure), texture contrast, sensor noise,
# vignetting — with wider light levels and faster motion, and three more scikit-image photos
# (retina, cell, logo). Evaluation textures (brick, chelsea, clock) stay held out.
#   bash scripts/make_pretrain_data_varied.sh [TRAIN_DIR] [WIDTH HEIGHT SEED0]
#   bash scripts/make_pretrain_data_varied.sh data/synth_train_varied 752 480 300
set -e
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
TRAIN_DIR=${1:-data/synth_train_varied}
WIDTH=${2:-752}
HEIGHT=${3:-480}
SEED0=${4:-300}
WORKERS=${WORKERS:-1}
TEX=camera,astronaut,grass,gravel,coffee,rocket,text,moon,page,coins,hubble_deep_field,immunohistochemistry,retina,cell,logo
scenes=(room hall corridor random)
pick() { echo "$1" | cut -d' ' -f$(($2 + 1)); }
i=0
for preset in euroc_like tumvi_like; do
  for s in 0 1 2 3 4 5 6 7; do
    k=$(( (s + 4 * (i / 8)) % 8 ))
    $PY scripts/make_synthetic.py --out $TRAIN_DIR/${preset}_${scenes[$((s % 4))]}_s$((SEED0+i)) \
      --preset $preset --seconds 15 --seed $((SEED0+i)) --width $WIDTH --height $HEIGHT \
      --scene ${scenes[$((s % 4))]} --texture-set $TEX \
      --light-level $(pick "0.4 0.7 1.0 1.4 0.55 1.2 0.85 1.1" $k) \
      --light-change $(pick "0.2 0.0 0.4 0.1 0.3 0.0 0.2 0.4" $k) \
      --aggressiveness $(pick "1.2 1.8 0.8 1.5 1.0 1.7 1.3 0.9" $k) \
      --exposure-ms $(pick "6 0 12 4 0 10 3 8" $k) \
      --contrast $(pick "0.5 1.2 0.8 0.6 1.3 0.9 0.7 1.0" $k) \
      --image-noise $(pick "2.5 1.0 3.0 1.5 2.0 1.2 3.5 1.8" $k) \
      --vignetting $(pick "0.4 0.1 0.3 0.45 0.2 0.35 0.15 0.25" $k) \
      --blur-sigma $(pick "0.0 0.6 0.0 0.3 0.8 0.0 0.4 0.0" $k) \
      --no-progress --workers $WORKERS --overwrite > /dev/null
    i=$((i+1))
  done
done
echo done
