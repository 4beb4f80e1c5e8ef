#!/usr/bin/env bash
# Regenerate the shipped intent-model weights (predictors/weights/*.pt) from scratch.
# Records the training / test traffic under DATA (default /work/data, not committed),
# trains SA-LSTM and DSA-DLC with fixed seeds and evaluates them. The same seeds give
# the same recordings and, with torch on one thread, the same weights.
# Usage: benchmarks/train_shipped.sh [DATA_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-/work/data}
L=${LANECHANGE:-lanechange}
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
record test_highway 10 2001
record transfer_freeway 10 3001

TRAIN=(--data "$DATA/train_a.csv" --data "$DATA/train_b.csv" --data "$DATA/train_c.csv"
       --data "$DATA/train_d.csv")
$L train --model sa-lstm "${TRAIN[@]}" --history 12 --epochs 30 --seed 0 --out "$DATA/shipped_sa_lstm"
$L train --model dsa-dlc "${TRAIN[@]}" --history 20 --epochs 30 --seed 0 --out "$DATA/shipped_dsa_dlc"
cp "$DATA/shipped_sa_lstm/model.pt" predictors/weights/sa_lstm.pt
cp "$DATA/shipped_sa_lstm/train_log.json" predictors/weights/sa_lstm.train_log.json
cp "$DATA/shipped_dsa_dlc/model.pt" predictors/weights/dsa_dlc.pt
cp "$DATA/shipped_dsa_dlc/train_log.json" predictors/weights/dsa_dlc.train_log.json
for m in sa_lstm dsa_dlc; do
  for t in test_highway transfer_freeway; do
    $L eval-predictor --model predictors/weights/$m.pt --data "$DATA/$t.csv" \
      --json "$DATA/eval_${m}_$t.json"
  done
done
