#!/usr/bin/env bash
# Coverage-guided fuzzing (cargo-fuzz / libFuzzer, AddressSanitizer) of every reader of
# outside data, one target after another, each for SECONDS (default 420).
#   tools/fuzz.sh [SECONDS] [TARGET ...]      (targets: `cargo +nightly fuzz list` in fuzz/)
#   tools/fuzz.sh --summary                   (the table again, from fuzz/logs/)
# Needs `cargo install cargo-fuzz` and a nightly toolchain (`rustup toolchain install
# nightly`). Builds the targets once, starts from the seeds of fuzz/src/targets.rs (written
# to fuzz/corpus/TARGET/), keeps the corpora between runs, and writes fuzz/logs/TARGET.log
# (libFuzzer's output, each line stamped with the seconds since the fuzzer started) and
# the summary fuzz/logs/summary.tsv: executions, edges covered at the end and at half time,
# and when coverage last grew (the plateau). A single allocation over 64 MiB, a process
# over 2 GiB, an input running over 5 s or a panic stops the target with an artifact in
# fuzz/artifacts/TARGET/ (replay: cargo +nightly fuzz run TARGET FILE).
set -euo pipefail
cd "$(dirname "$0")/../fuzz"

summary() { # LOG SECONDS RC
  awk -v secs="$2" -v rc="$3" -v t="$(basename "$1" .log)" '
    /stat::number_of_executed_units:/ { execs = $NF }
    /#[0-9]+\t(NEW|REDUCE|pulse|DONE|INITED)/ {
      for (i = 1; i <= NF; i++) if ($i == "cov:") {
        c = $(i + 1) + 0
        if (c > cov) { cov = c; grew = $1 }
        if ($1 <= secs / 2) half = c
      }
    }
    END {
      printf "%s\t%s\t%s\t%.0f\t%s\t%s\t%s\t%s\n", t, secs, execs, execs / secs, half, cov, grew,
        (rc == 0 ? "ok" : "FAILED rc=" rc " (see fuzz/artifacts/" t ")")
    }' "$1"
}
header='target\tseconds\texecutions\texec_per_s\tcov_at_half_time\tcov_at_end\tlast_new_cov_s\tresult'

if [ "${1:-}" = "--summary" ]; then
  printf "$header\n"; cat logs/summary.tsv 2>/dev/null | grep -v '^target' ; exit 0
fi
secs=${1:-420}
shift || true
if [ $# -gt 0 ]; then targets=("$@"); else mapfile -t targets < <(cargo +nightly fuzz list); fi
cargo +nightly fuzz build -O
bin=target/x86_64-unknown-linux-gnu/release
cargo run -q --release --bin write_seeds -- corpus > /dev/null
mkdir -p logs
[ -f logs/summary.tsv ] || printf "$header\n" > logs/summary.tsv
for t in "${targets[@]}"; do
  mkdir -p "artifacts/$t"
  start=$(date +%s.%N)
  set +e
  "$bin/$t" "corpus/$t" -max_total_time="$secs" -timeout=5 -rss_limit_mb=2048 \
    -malloc_limit_mb=64 -dict=dict.txt -print_final_stats=1 -artifact_prefix="artifacts/$t/" 2>&1 \
    | while IFS= read -r line; do
        printf '%8.1f %s\n' "$(echo "$(date +%s.%N) - $start" | bc)" "$line"
      done > "logs/$t.log"
  rc=${PIPESTATUS[0]}
  set -e
  summary "logs/$t.log" "$secs" "$rc" | tee -a logs/summary.tsv
done
