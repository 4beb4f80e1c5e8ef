#!/usr/bin/env bash
# Regenerate the shipped intent-model weights (predictors/weights/*.pt) from scratch.
# Records the training / test traffic under DATA (default runs/data, not committed),
# trains SA-LSTM and DSA-DLC with fixed seeds and evaluates them. The same seeds give
# the same recordings and, with torch on one thread, the same weights.
# Usage: benchmarks/train_shipped.sh [DATA_DIR]
# WEIGHTS=DIR puts the new weights there instead of predictors/weights (to compare
# them with the shipped ones before replacing them).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-runs/data}
L=${LANECHANGE:-lanechange}
W=${WEIGHTS:-predictors/weights}
mkdir -p "$W"
S=predictors/weights/scenarios
mkdir -p "$DATA"

record() {  # name minutes seed
  [ -f "$DATA/$1.csv" ] || $L data simulate --out "$DATA/$1.csv" --minutes "$2" --seed "$3" \
    --scenario "$S/$1.yaml"
}
record_sumo() {  # name minutes seed (needs pip install '.[sumo]')
  [ -f "$DATA/$1.csv" ] || $L data simulate --simulator sumo --out "$DATA/$1.csv" \
    --minutes "$2" --seed "$3" --scenario "$S/$1.yaml"
}
record train_a 16 101
record train_b 16 102
record train_c 8 103
record train_d 8 104
record train_e 10 105
record test_highway 10 2001
record transfer_freeway 10 3001
record_sumo sumo_a 8 201
record_sumo sumo_b 8 202
record_sumo sumo_c 8 203
record_sumo sumo_d 8 204
record_sumo sumo_test 6 3101

HIGHWAY=(--data "$DATA/train_a.csv" --data "$DATA/train_b.csv" --data "$DATA/train_c.csv"
         --data "$DATA/train_d.csv" --data "$DATA/train_e.csv")
SUMO=(--data "$DATA/sumo_a.csv" --data "$DATA/sumo_b.csv" --data "$DATA/sumo_c.csv"
      --data "$DATA/sumo_d.csv")
OPTS=(--epochs 30 --seed 0 --noise 0.5 --keep-multiplier 3)
# SA-LSTM (intent): both simulators, the ego's own kinematics and its leader only (issue
# 12's ablation, BENCHMARKS.md "Intent model on real drivers"); 15,000 segments per class
# and 20 epochs keep the training within minutes on a shared core.
$L train --model sa-lstm "${HIGHWAY[@]}" "${SUMO[@]}" --history 6 --epochs 20 --seed 0 \
  --noise 0.5 --keep-multiplier 3 --max-per-class 15000 --layout ego_front \
  --out "$DATA/shipped_sa_lstm"
# DSA-DLC (driving style): highway-env only, the recordings with driver styles.
$L train --model dsa-dlc "${HIGHWAY[@]}" --history 20 "${OPTS[@]}" --out "$DATA/shipped_dsa_dlc"
cp "$DATA/shipped_sa_lstm/model.pt" "$W/sa_lstm.pt"
cp "$DATA/shipped_sa_lstm/train_log.json" "$W/sa_lstm.train_log.json"
# Its calibration, refitted on every step of validation recordings of both simulators
# (seeds used nowhere else; predictors/weights/README.md):
val() {  # name scenario seed [sumo]
  if [ "${4:-}" = sumo ]; then
    [ -f "$DATA/$1.csv" ] || $L data simulate --simulator sumo --out "$DATA/$1.csv" \
      --minutes 3 --seed "$3" --scenario "$S/$2.yaml"
  else
    [ -f "$DATA/$1.csv" ] || $L data simulate --out "$DATA/$1.csv" --minutes 3 --seed "$3" \
      --scenario "$S/$2.yaml"
  fi
}
val val_a train_a 1101; val val_b train_b 1102; val val_c train_c 1103
val val_d train_d 1104; val val_e train_e 1105
val val_sumo_b sumo_b 1202 sumo; val val_sumo_d sumo_d 1204 sumo
$L calibrate --model "$W/sa_lstm.pt" --data "$DATA/val_a.csv" --data "$DATA/val_b.csv" \
  --data "$DATA/val_c.csv" --data "$DATA/val_d.csv" --data "$DATA/val_e.csv" \
  --data "$DATA/val_sumo_b.csv" --data "$DATA/val_sumo_d.csv"
cp "$DATA/shipped_dsa_dlc/model.pt" "$W/dsa_dlc.pt"
cp "$DATA/shipped_dsa_dlc/train_log.json" "$W/dsa_dlc.train_log.json"
REAL=${REAL:-../shared/data/ngsim}
for t in "$DATA/test_highway.csv" "$DATA/sumo_test.csv" "$REAL/us101_lanechangers_0805.csv" \
         "$REAL/us101_lanechangers_0820.csv"; do
  if [ -f "$t" ]; then
    $L eval-predictor --model "$W/sa_lstm.pt" --data "$t" \
      --json "$DATA/eval_sa_lstm_$(basename "$t" .csv).json"
  fi
done
$L eval-predictor --model "$W/dsa_dlc.pt" --data "$DATA/test_highway.csv" \
  --json "$DATA/eval_dsa_dlc_test_highway.json"
# Transfer (records transfer_linear / transfer_cosine on first use) and speed:
$L bench predictor-transfer --data-dir "$DATA" --model "$W/sa_lstm.pt" --model "$W/dsa_dlc.pt" \
  --json > "$DATA/bench_predictor_transfer.json"
$L bench predictor --json > "$DATA/bench_predictor.json"
# Table I / Table II with a real column: every model trained on both simulators (presence
# layout, neighbour dropout 0.5; DSA-DLC its own layout) and scored on the highway-env test
# and on real US-101, never trained on (a small recipe: 8 epochs, 8,000 segments per class):
$L reproduce --train "$DATA/train_a.csv" --train "$DATA/train_b.csv" --train "$DATA/train_c.csv" \
  --train "$DATA/train_d.csv" --train "$DATA/train_e.csv" --train "$DATA/sumo_a.csv" \
  --train "$DATA/sumo_b.csv" --train "$DATA/sumo_c.csv" --train "$DATA/sumo_d.csv" \
  --test "$DATA/test_highway.csv" --out "$DATA/reproduce" --history 12 --epochs 8 \
  --max-per-class 8000 --seed 0 --layout presence --neighbour-dropout 0.5 \
  --real "$REAL/us101_lanechangers_0805.csv" --real "$REAL/us101_lanechangers_0820.csv"
