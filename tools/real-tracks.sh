#!/usr/bin/env bash
# Reproduces the real-track figures of the README: monocular-like detections made from the
# KITTI tracking ground truth with `ttl perturb`, refined with `ttl refine` (oxts on 0000,
# ORB-SLAM3 poses elsewhere), scored with `ttl eval`. Usage: tools/real-tracks.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
K=../shared/data/kitti
W=${1:-/tmp/ttl-real-tracks}
[ -n "${TTL:-}" ] || cargo build --release --quiet
T=${TTL:-target/release/ttl}
GT=$K/tracking/training/label_02
mkdir -p "$W"
echo '{"depth_sigma":0.04,"depth_bias_sigma":0.0}' > "$W/noise-per-frame.json"
row() { # name det-dir [extra eval args]
  local name=$1 det=$2; shift 2
  $T eval --gt $GT --det "$det" "$@" | awk -v n="$name" '
    /AP_R40@0.70, 0.50, 0.50/ {f=1; next}
    f && /^bev/ {sub(/bev  AP:/,""); b=$0}
    f && /^3d/ {sub(/3d   AP:/,""); d=$0; f=0}
    END {printf "%-34s BEV@0.5 R40 %s | 3D@0.5 R40 %s\n", n, b, d}'
}
for noise in default per-frame; do
  nf=""; [ $noise = per-frame ] && nf="--noise $W/noise-per-frame.json"
  $T perturb --gt $GT --out "$W/$noise/det" --seed 1 $nf > /dev/null
  echo "== noise model: $noise"
  row "noisy input" "$W/$noise/det"
  for rule in robust paper; do
    for model in pwlinear linear spline; do
      out="$W/$noise/$rule-$model"
      $T refine $K/tracking --detections "$W/$noise/det" --motion-rule $rule --motion-model $model --out "$out" > /dev/null
    done
    row "refined, $rule rule" "$W/$noise/$rule-pwlinear/label_02"
    $T eval --gt $GT --det "$W/$noise/$rule-pwlinear/label_02" --motion "$W/$noise/$rule-pwlinear" | sed -n '/^motion state/,/^ground-truth/p'
    row "  moving only: noisy input" "$W/$noise/det" --only moving
    for model in pwlinear linear spline; do
      row "  moving only: $model" "$W/$noise/$rule-$model/label_02" --only moving
    done
  done
done
echo "== tracker on PointRCNN (lidar) detections"
$T refine $K/tracking --detections $K/detections/pointrcnn_ab3dmot/training/Car --mode none --out "$W/pointrcnn" > /dev/null
$T eval --gt $GT --det "$W/pointrcnn/label_02" --tracks | tail -1
