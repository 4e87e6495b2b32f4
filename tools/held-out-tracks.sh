#!/usr/bin/env bash
# The real-track table that cannot overfit: settings are chosen on KITTI tracking training
# sequences 0000–0010 ("tune") and reported on 0011–0020 ("held out"), under three noise
# models (`ttl perturb --noise-model default|runs|per-frame`, seed 1) and on the PointRCNN
# lidar detections (the tracker alone, and the default refinement). No lidar; oxts on 0000,
# ORB-SLAM3 poses elsewhere.
#
# Usage: tools/held-out-tracks.sh [WORKDIR [REFINE ARGS...]]
#   KITTI=DIR   the KITTI folder (default: shared/data/kitti beside the clone)
#   TTL=BIN     a ttl binary (default: a release build of this checkout)
#   SEEDS="1 2" perturb seeds (default 1)
#   SPLITS=tune only the tune split: choose a setting without seeing the held-out rows
#   MODELS="…"  noise models (default: "default runs per-frame"); a path to a JSON file is
#               passed as `--noise FILE` (e.g. assets/noise/bias-either-way.json)
# e.g. tools/held-out-tracks.sh /tmp/ho --preset paper
# Needs jq.
set -euo pipefail
cd "$(dirname "$0")/.."
K=${KITTI:-../shared/data/kitti}
W=${1:-/tmp/ttl-held-out}
shift || true
EXTRA=("$@")
[ -n "${TTL:-}" ] || cargo build --release --quiet
T=${TTL:-target/release/ttl}
GT=$K/tracking/training/label_02
TUNE=0000,0001,0002,0003,0004,0005,0006,0007,0008,0009,0010
HELD=0011,0012,0013,0014,0015,0016,0017,0018,0019,0020
mkdir -p "$W"
# The sequences of the splits asked for, refined in one run.
run_seqs() {
  local s r=""
  for s in ${SPLITS:-tune held}; do
    if [ "$s" = held ]; then r="$r,$HELD"; else r="$r,$TUNE"; fi
  done
  echo "${r#,}"
}

bev_mod() { jq '.Car["iou_0.5"].bev.r40[1]' "$1"; }
# Output boxes of a split, and those in no track (track id −1).
boxes() { # dir split
  local n=0 u=0 s
  for s in ${2//,/ }; do
    [ -f "$1/label_02/$s.txt" ] || continue
    n=$((n + $(wc -l < "$1/label_02/$s.txt")))
    u=$((u + $(awk '$2 == -1' "$1/label_02/$s.txt" | wc -l)))
  done
  echo "$n $u"
}
tracks_line() { # eval --tracks text → "tracks/GT mostly%"
  sed -n 's/.*≥ 80 % of their frames: [0-9]* (\([0-9.]*\) %).*tracks per ground-truth track: \([0-9.]*\);.*/\2 \1/p'
}

printf '%-9s %-5s %4s | %-15s | %-16s | %-16s | %-10s | %-9s | %s\n' \
  noise split seed "AP BEV in → out" "static % (boxes)" "moving % (boxes)" "undecided" "tracks/GT" "mostly tracked"
for model in ${MODELS:-default runs per-frame}; do
  noise=$(basename "$model" .json)
  if [ "${model%.json}" != "$model" ]; then how=(--noise "$model"); else how=(--noise-model "$model"); fi
  for seed in ${SEEDS:-1}; do
    det="$W/$noise-$seed/det"
    [ -d "$det" ] || $T perturb --gt "$GT" --out "$det" --seed "$seed" "${how[@]}" > /dev/null
    # One run over the splits asked for, as a user refines a dataset (the detector's
    # per-car depth-scale spread is measured over every sequence of a run).
    out="$W/$noise-$seed/run"
    rm -rf "$out"
    $T refine "$K/tracking" --detections "$det" --seq "$(run_seqs)" --out "$out" "${EXTRA[@]}" > /dev/null
    for split in ${SPLITS:-tune held}; do
      seqs=$TUNE; [ $split = held ] && seqs=$HELD
      $T eval --gt "$GT" --det "$det" --seq "$seqs" --json "$out.$split.in.json" > /dev/null
      # The motion table reads every report of a folder: the split's alone.
      rm -rf "$out.$split"; mkdir -p "$out.$split/report"
      for s in ${seqs//,/ }; do
        [ -f "$out/report/$s.json" ] && ln -s "$(cd "$out/report" && pwd)/$s.json" "$out.$split/report/"
      done
      $T eval --gt "$GT" --det "$out/label_02" --seq "$seqs" --motion "$out.$split" --json "$out.$split.json" > /dev/null
      read -r tpg mostly < <($T eval --gt "$GT" --det "$out/label_02" --seq "$seqs" --tracks | tracks_line)
      read -r n untracked < <(boxes "$out" "$seqs")
      undecided=$(jq '.motion.undecided' "$out.$split.json")
      printf '%-9s %-5s %4s | %6.2f → %6.2f | %6.2f (%6d) | %6.2f (%6d) | %7.1f %% | %9s | %s %%\n' \
        "$noise" "$split" "$seed" "$(bev_mod "$out.$split.in.json")" "$(bev_mod "$out.$split.json")" \
        "$(jq '.motion.static.precision' "$out.$split.json")" "$(jq '.motion.static.boxes' "$out.$split.json")" \
        "$(jq '.motion.moving.precision' "$out.$split.json")" "$(jq '.motion.moving.boxes' "$out.$split.json")" \
        "$(echo "$undecided $untracked $n" | awk '{ print 100 * ($1 + $2) / $3 }')" "$tpg" "$mostly"
    done
  done
done
for mode in none temporal; do
  echo "== PointRCNN (lidar) detections, --mode $mode (none: the tracker alone; temporal: the default refinement)"
  out="$W/pointrcnn-$mode/run"
  rm -rf "$out"
  $T refine "$K/tracking" --detections "$K/detections/pointrcnn_ab3dmot/training/Car" --seq "$(run_seqs)" \
    --mode $mode --out "$out" "${EXTRA[@]}" > /dev/null
  for split in ${SPLITS:-tune held}; do
    seqs=$TUNE; [ $split = held ] && seqs=$HELD
    echo "$split: $($T eval --gt "$GT" --det "$out/label_02" --seq "$seqs" --tracks | tail -1)"
  done
done
