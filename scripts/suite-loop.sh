#!/usr/bin/env bash
# Runs the README's test command N times in a row on a clean clone of HEAD (or of REV), and
# stops at the first failure, keeping its log: the check that the suite never flakes.
#
#   scripts/suite-loop.sh [-n RUNS] [-r REV] [-o OUT]
#
# Each run's output goes to OUT/suite-K.log; the totals of every run's `test result:`
# lines are printed as one line per run. A warm build directory speeds the first build:
# set LASSO_WARM_BUILD=path/to/build to copy it into the clone first.
set -uo pipefail
runs=20 rev=HEAD out=${TMPDIR:-/tmp}/lasso-suite-$$
while [ $# -gt 0 ]; do
  case "$1" in
    -n) runs=$2; shift 2 ;;
    -r) rev=$2; shift 2 ;;
    -o) out=$2; shift 2 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
repo=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$out"
clone="$out/clone"
rm -rf "$clone"
git clone -q "$repo" "$clone" && git -C "$clone" checkout -q "$(git -C "$repo" rev-parse "$rev")" || exit 2
[ -n "${LASSO_WARM_BUILD:-}" ] && cp -a "$LASSO_WARM_BUILD" "$clone/build"
echo "suite loop: $runs runs of $(git -C "$clone" log --oneline -1) in $clone"
for k in $(seq 1 "$runs"); do
  start=$(date +%s)
  (cd "$clone" && cargo test --workspace --release) >"$out/suite-$k.log" 2>&1
  rc=$?
  totals=$(grep -o 'test result: .*' "$out/suite-$k.log" \
    | awk '{p+=$4; f+=$6} END {printf "%d passed, %d failed", p, f}')
  echo "run $k: exit $rc, $totals, $(( $(date +%s) - start )) s"
  if [ "$rc" -ne 0 ]; then
    echo "run $k failed: its log is $out/suite-$k.log"
    exit 1
  fi
done
echo "$runs consecutive runs passed"
