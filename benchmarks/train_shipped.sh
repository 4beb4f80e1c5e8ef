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
record train_a 16 101
record train_b 16 102
record train_c 16 103
record train_d 16 104
record train_e 10 105
record test_highway 10 2001
record transfer_freeway 10 3001

TRAIN=(--data "$DATA/train_a.csv" --data "$DATA/train_b.csv" --data "$DATA/train_c.csv"
       --data "$DATA/train_d.csv" --data "$DATA/train_e.csv")
OPTS=(--epochs 30 --seed 0 --noise 0.5 --keep-multiplier 3)
$L train --model sa-lstm "${TRAIN[@]}" --history 6 "${OPTS[@]}" --out "$DATA/shipped_sa_lstm"
$L train --model dsa-dlc "${TRAIN[@]}" --history 20 "${OPTS[@]}" --out "$DATA/shipped_dsa_dlc"
cp "$DATA/shipped_sa_lstm/model.pt" "$W/sa_lstm.pt"
cp "$DATA/shipped_sa_lstm/train_log.json" "$W/sa_lstm.train_log.json"
cp "$DATA/shipped_dsa_dlc/model.pt" "$W/dsa_dlc.pt"
cp "$DATA/shipped_dsa_dlc/train_log.json" "$W/dsa_dlc.train_log.json"
$L eval-predictor --model "$W/sa_lstm.pt" --data "$DATA/test_highway.csv" \
  --json "$DATA/eval_sa_lstm_test_highway.json"
$L eval-predictor --model "$W/dsa_dlc.pt" --data "$DATA/test_highway.csv" \
  --json "$DATA/eval_dsa_dlc_test_highway.json"
# Transfer (records transfer_linear / transfer_cosine on first use) and speed:
$L bench predictor-transfer --data-dir "$DATA" --model "$W/sa_lstm.pt" --model "$W/dsa_dlc.pt" \
  --json > "$DATA/bench_predictor_transfer.json"
$L bench predictor --json > "$DATA/bench_predictor.json"
# Table I / Table II (paper balancing, keep-multiplier 1; test on another seed and density):
$L reproduce --train "$DATA/train_a.csv" --train "$DATA/train_b.csv" --train "$DATA/train_c.csv" \
  --train "$DATA/train_d.csv" --test "$DATA/test_highway.csv" --out "$DATA/reproduce" \
  --history 12 --epochs 30 --seed 0
