#!/usr/bin/env bash
# Where a target's coverage grew in the second half of its last `tools/fuzz.sh` run: the
# corpus entries written before half time are replayed, then the whole corpus, each with
# libFuzzer's -print_coverage=1, and the edges covered per crate are compared (our own code
# under src/, serde_json, std, …). Growth only inside a parser crate means our code has
# plateaued while the fuzzer still explores the dependency.
#   tools/fuzz-growth.sh TARGET SECONDS      (SECONDS: the length of that run)
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
t=$1; secs=$2
bin=target/x86_64-unknown-linux-gnu/release/$t
end=$(stat -c %Y "logs/$t.log")
half=$((end - secs / 2))
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir "$tmp/half"
find "corpus/$t" -type f ! -newermt "@$half" -exec cp {} "$tmp/half/" \;
cover() { "$bin" "$1" -runs=0 -print_coverage=1 -malloc_limit_mb=64 -rss_limit_mb=2048 2>&1 | grep "COVERED_FUNC:" || true; }
cover "$tmp/half" > "$tmp/a"
cover "corpus/$t" > "$tmp/b"
echo "$t: corpus $(ls "$tmp/half" | wc -l) entries at half time, $(ls "corpus/$t" | wc -l) at the end"
awk -v root="$(cd .. && pwd)" '
  function crate(src) {
    if (index(src, root "/src/") == 1) return "time-to-label/src"
    if (match(src, /registry\/src\/[^\/]+\/[^\/]+\//)) { s = substr(src, RSTART, RLENGTH); n = split(s, p, "/"); return p[n - 1] }
    if (src ~ /rustc/) return "std"
    return "other"
  }
  {
    for (i = 1; i <= NF; i++) if ($i == "edges:") { split($(i + 1), e, "/"); break }
    src = $NF; sub(/:[0-9]+$/, "", src); key = $0; sub(/hits: [0-9]+ edges: [0-9]+\/[0-9]+ /, "", key)
    if (FNR == NR) { half[key] = e[1]; next }
    c = crate(src); cov[c] += e[1]; gain[c] += e[1] - half[key]
  }
  END { for (c in cov) if (cov[c] > 0) printf "  %-22s %5d edges covered, %+d in the second half\n", c, cov[c], gain[c] }
' "$tmp/a" "$tmp/b" | sort -k2 -n -r
