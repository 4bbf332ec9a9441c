#!/usr/bin/env bash
# Reproduces (or rules out) real-time stalls: N real-time runs of the thesis, one after the
# other, under a CPU load of LOAD jobs (stress-ng, or `lasso campaign` with --load campaign).
# Each run's JSON summary goes to OUT/run-K.json and its stderr to OUT/run-K.err; a run that
# fails or ends in anything but contact is a stall candidate and is listed at the end.
#
#   scripts/stress-realtime.sh [-n RUNS] [-l LOAD_JOBS] [-k stress|campaign|none] [-o OUT]
#                              [-- extra lasso run options]
set -uo pipefail
runs=200 load=2 kind=stress out=${TMPDIR:-/tmp}/lasso-stress-$$
while [ $# -gt 0 ]; do
  case "$1" in
    -n) runs=$2; shift 2 ;;
    -l) load=$2; shift 2 ;;
    -k) kind=$2; shift 2 ;;
    -o) out=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
cd "$(dirname "$0")/.."
exe=${LASSO:-build/release/lasso}
[ -x "$exe" ] || cargo build --release --bin lasso || exit 2
mkdir -p "$out"
loadpid=
case "$kind" in
  stress)
    command -v stress-ng >/dev/null || { echo "stress-ng missing: apt-get install stress-ng" >&2; exit 2; }
    stress-ng --cpu "$load" --quiet & loadpid=$! ;;
  campaign)
    ( while :; do "$exe" campaign --runs 400 --jobs "$load" >/dev/null 2>&1; done ) & loadpid=$! ;;
  none) ;;
  *) echo "unknown load kind $kind" >&2; exit 2 ;;
esac
trap '[ -n "$loadpid" ] && kill -- "$loadpid" 2>/dev/null; pkill -P "$loadpid" 2>/dev/null' EXIT
bad=0
for k in $(seq 1 "$runs"); do
  if ! timeout 120 "$exe" run --mode realtime --no-record --json "$@" >"$out/run-$k.json" 2>"$out/run-$k.err"; then
    bad=$((bad + 1)); echo "run $k: exit $? ($(tail -1 "$out/run-$k.err"))"
  elif ! grep -q "\"outcome\": *\"contact\"" "$out/run-$k.json"; then
    bad=$((bad + 1)); echo "run $k: $(grep -o '"outcome_detail": *"[^"]*"' "$out/run-$k.json")"
  fi
  [ $((k % 20)) -eq 0 ] && echo "$k runs, $bad failed"
done
misses=$(cat "$out"/run-*.json | grep -o '"deadline_misses": *[0-9]*' | awk -F: '{s+=$2} END {print s+0}')
steal=$(cat "$out"/run-*.json | grep -o '"steal_ms": *[0-9.]*' | awk -F: '{s+=$2} END {printf "%.0f", s}')
echo "$runs runs under $kind load of $load jobs: $bad failed or stalled; deadline misses (all lines) $misses; hypervisor steal $steal ms in all; files in $out"
[ "$bad" -eq 0 ]
