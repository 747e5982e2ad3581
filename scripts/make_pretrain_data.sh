#!/bin/bash
# The pre-training (16 sequences) and held-out evaluation (4 sequences, unseen seeds and
# textures) data of the shipped front-end weights: 376x240 with training seeds 100-115, and a
# full-resolution set (752x480, training seeds 200-215) for the phase-5 fine-tuning.
#   bash scripts/make_pretrain_data.sh [TRAIN_DIR] [EVAL_DIR] [WIDTH HEIGHT TRAIN_SEED0]
#   bash scripts/make_pretrain_data.sh data/synth_train_752 data/synth_eval_752 752 480 200
set -e
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
TRAIN_DIR=${1:-data/synth_train}
EVAL_DIR=${2:-data/synth_eval}
WIDTH=${3:-376}
HEIGHT=${4:-240}
SEED0=${5:-100}
WORKERS=${WORKERS:-1}
TRAIN_TEX=camera,astronaut,grass,gravel,coffee,rocket,text,moon,page,coins,hubble_deep_field,immunohistochemistry
EVAL_TEX=brick,chelsea,clock
scenes=(room hall corridor random)
i=0
for preset in euroc_like tumvi_like; do
  for s in 0 1 2 3 4 5 6 7; do
    scene=${scenes[$((s % 4))]}
    light=$(echo "0.5 0.8 1.0 1.3 0.65 1.15 0.9 1.2" | cut -d' ' -f$((s+1)))
    aggr=$(echo "0.8 1.0 1.3 1.6 1.0 1.2 0.7 1.4" | cut -d' ' -f$((s+1)))
    change=$(echo "0.0 0.3 0.0 0.2 0.4 0.0 0.1 0.3" | cut -d' ' -f$((s+1)))
    blur=$(echo "0.0 0.5 0.0 0.8 0.0 0.3 1.0 0.0" | cut -d' ' -f$((s+1)))
    $PY scripts/make_synthetic.py --out $TRAIN_DIR/${preset}_${scene}_s$((SEED0+i)) \
      --preset $preset --seconds 15 --seed $((SEED0+i)) --width $WIDTH --height $HEIGHT --scene $scene \
      --texture-set $TRAIN_TEX --light-level $light --light-change $change \
      --aggressiveness $aggr --blur-sigma $blur --no-progress --workers $WORKERS --overwrite > /dev/null
    i=$((i+1))
  done
done
j=0
for preset in euroc_like tumvi_like; do
  for scene in room corridor; do
    $PY scripts/make_synthetic.py --out $EVAL_DIR/${preset}_${scene}_s$((900+j)) \
      --preset $preset --seconds 10 --seed $((900+j)) --width $WIDTH --height $HEIGHT --scene $scene \
      --texture-set $EVAL_TEX --light-level 0.9 --light-change 0.2 --aggressiveness 1.1 \
      --no-progress --workers $WORKERS --overwrite > /dev/null
    j=$((j+1))
  done
done
echo done
