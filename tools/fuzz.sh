#!/usr/bin/env bash
# Coverage-guided fuzzing (cargo-fuzz / libFuzzer, AddressSanitizer) of every reader of
# outside data, one target after another, each for SECONDS (default 420).
#   tools/fuzz.sh [SECONDS] [TARGET ...]      (targets: `cargo fuzz list` in fuzz/)
# Needs `cargo install cargo-fuzz` and a nightly toolchain (`rustup toolchain install
# nightly`). Starts from the seeds of fuzz/src/targets.rs (written to fuzz/corpus/), keeps
# the corpora between runs, and writes fuzz/logs/TARGET.log (libFuzzer's output, each line
# stamped with the seconds since the start) and fuzz/logs/summary.tsv: executions, final
# coverage, and when coverage last grew (the plateau). Any single allocation over 64 MiB,
# a process over 2 GiB, an input running over 5 s or a panic stops the target with an
# artifact in fuzz/artifacts/TARGET/ (replay: cargo +nightly fuzz run TARGET FILE).
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
secs=${1:-420}
shift || true
if [ $# -gt 0 ]; then targets=("$@"); else mapfile -t targets < <(cargo +nightly fuzz list); fi
cargo +nightly fuzz build -O
cargo run -q --release --bin write_seeds -- corpus > /dev/null
mkdir -p logs
[ -f logs/summary.tsv ] || printf 'target\tseconds\texecutions\texec_per_s\tcov\tft\tcorpus\tlast_new_cov_s\tresult\n' > logs/summary.tsv
for t in "${targets[@]}"; do
  mkdir -p "artifacts/$t"
  start=$(date +%s.%N)
  set +e
  cargo +nightly fuzz run -O "$t" "corpus/$t" -- \
    -max_total_time="$secs" -timeout=5 -rss_limit_mb=2048 -malloc_limit_mb=64 \
    -dict=dict.txt -print_final_stats=1 -artifact_prefix="artifacts/$t/" 2>&1 \
    | while IFS= read -r line; do
        printf '%8.1f %s\n' "$(echo "$(date +%s.%N) - $start" | bc)" "$line"
      done > "logs/$t.log"
  rc=${PIPESTATUS[0]}
  set -e
  # The status lines: "STAMP #N<TAB>NEW|REDUCE|pulse|DONE cov: C ft: F corp: K/..."
  read -r execs last ft corp grew < <(awk '
    /stat::number_of_executed_units:/ { execs = $NF }
    /#[0-9]+\t(NEW|REDUCE|pulse|DONE|INITED)/ {
      for (i = 1; i <= NF; i++) {
        if ($i == "cov:" && $(i + 1) + 0 > cov) { cov = $(i + 1) + 0; grew = $1 }
        if ($i == "ft:") ft = $(i + 1)
        if ($i == "corp:") { split($(i + 1), c, "/"); corp = c[1] }
      }
    }
    END { printf "%s %s %s %s %s\n", execs ? execs : "?", cov ? cov : "?", ft ? ft : "?", corp ? corp : "?", grew ? grew : "?" }
  ' "logs/$t.log")
  eps=$(awk -v e="${execs:-0}" -v s="$secs" 'BEGIN{printf "%.0f", e/s}')
  result=$([ "$rc" -eq 0 ] && echo ok || echo "FAILED rc=$rc (see artifacts/$t)")
  printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$t" "$secs" "${execs:-?}" "$eps" "${last:-?}" "${ft:-?}" "${corp:-?}" "${grew:-?}" "$result" | tee -a logs/summary.tsv
done
