#!/usr/bin/env bash
# Lidar acceptance on demo sequences of seeds no test uses: AP BEV@0.5 and AP 3D@0.5
# (Moderate, R40) for --mode none, chamfer and temporal, with the paper's symmetric Chamfer
# term, the visibility-aware variant, and that variant with the lidar pre-pass, each with the
# instance masks and without them (`-frustum`: the 2D box's frustum path), plus the motion
# table of the temporal run.
# Usage: [VARIANTS="symmetric ..."] [TTL=BINARY] tools/lidar-acceptance.sh [WORKDIR] [SEEDS...]
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/ttl-lidar-acceptance}; shift || true
SEEDS=${*:-11 12 13 14 15}
# TTL=path/to/ttl runs that binary instead of building this checkout.
if [ -z "${TTL:-}" ]; then cargo build --release --quiet; fi
T=${TTL:-target/release/ttl}
mkdir -p "$W"
for seed in $SEEDS; do
  D=$W/seed$seed
  [ -d "$D/training" ] || $T demo "$D" --seed "$seed" > /dev/null
  echo '{"chamfer_variant":"symmetric"}' > "$W/symmetric.json"
  echo '{"chamfer_variant":"visible"}' > "$W/visible.json"
  echo '{"chamfer_variant":"visible","lidar_prepass":true}' > "$W/visible-prepass.json"
  echo '{"chamfer_variant":"symmetric","use_masks":false}' > "$W/symmetric-frustum.json"
  echo '{"chamfer_variant":"visible","use_masks":false}' > "$W/visible-frustum.json"
  echo '{"chamfer_variant":"visible","lidar_prepass":true,"use_masks":false}' > "$W/visible-prepass-frustum.json"
  for variant in ${VARIANTS:-symmetric visible visible-prepass symmetric-frustum visible-frustum visible-prepass-frustum}; do
    line="seed $seed $variant:"
    for mode in none chamfer temporal; do
      out=$D/$variant-$mode
      $T refine "$D" --detections "$D/training/detections" --mode $mode --config "$W/$variant.json" --out "$out" --force > /dev/null
      ap=$($T eval --gt "$D" --det "$out/label_02" | awk '/AP_R40@0.70, 0.50, 0.50/ {f=1; next} f && /^bev/ {split($3,a,","); b=a[1]} f && /^3d/ {split($3,c,","); d=c[1]; f=0} END {printf "%s/%s", b, d}')
      line="$line $mode $ap"
    done
    motion=$($T eval --gt "$D" --det "$out/label_02" --motion "$out" | awk '/^(static|moving)/ {printf "%s %s%% (%s) ", $1, $3, $2}')
    echo "$line | $motion"
  done
done
