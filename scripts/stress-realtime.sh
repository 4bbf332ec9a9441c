#!/usr/bin/env bash
# Reproduces (or rules out) real-time stalls: N real-time runs of the thesis, one after the
# other, under a CPU load of LOAD jobs (stress-ng, or `lasso campaign` with --load campaign).
# Each run's JSON summary goes to OUT/run-K.json and its stderr to OUT/run-K.err; a run that
# fails or ends in anything but contact is a stall candidate and is listed at the end.
#
#   scripts/stress-realtime.sh [-n RUNS] [-l LOAD_JOBS] [-k stress|campaign|none] [-o OUT] [-y]
#                              [-- extra lasso run options]
#
# -y also runs cyclictest (Debian's rt-tests, installed if missing) for the whole batch: one
# SCHED_FIFO 99 thread per CPU, memory locked, waking every 1 ms. Nothing in the guest can
# preempt it, so its worst wake-up is the platform's floor (kernel plus hypervisor): a lasso
# process at a lower priority cannot hold a deadline the platform itself misses.
set -uo pipefail
runs=200 load=2 kind=stress out=${TMPDIR:-/tmp}/lasso-stress-$$ cyc=
while [ $# -gt 0 ]; do
  case "$1" in
    -n) runs=$2; shift 2 ;;
    -l) load=$2; shift 2 ;;
    -k) kind=$2; shift 2 ;;
    -o) out=$2; shift 2 ;;
    -y) cyc=1; shift ;;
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
cycpid=
if [ -n "$cyc" ]; then
  command -v cyclictest >/dev/null || apt-get install -y rt-tests >/dev/null 2>&1 ||
    { echo "cyclictest missing and rt-tests could not be installed" >&2; exit 2; }
  cyclictest -m -p 99 -t "$(nproc)" -a "0-$(($(nproc) - 1))" -i 1000 -q -h 30000 >"$out/cyclictest.txt" 2>&1 &
  cycpid=$!
fi
trap '[ -n "$loadpid" ] && kill -- "$loadpid" 2>/dev/null; pkill -P "$loadpid" 2>/dev/null; [ -n "$cycpid" ] && kill -INT "$cycpid" 2>/dev/null' EXIT
bad=0
for k in $(seq 1 "$runs"); do
  if ! timeout 120 "$exe" run --mode realtime --no-record --json "$@" >"$out/run-$k.json" 2>"$out/run-$k.err"; then
    bad=$((bad + 1)); echo "run $k: exit $? ($(tail -1 "$out/run-$k.err"))"
  elif ! grep -q "\"outcome\": *\"contact\"" "$out/run-$k.json"; then
    bad=$((bad + 1)); echo "run $k: $(grep -o '"outcome_detail": *"[^"]*"' "$out/run-$k.json")"
  fi
  [ $((k % 20)) -eq 0 ] && echo "$k runs, $bad failed"
done
misses=$(cat "$out"/run-*.json | grep -o "\"deadline_misses\": *[0-9]*, *\"deadlines\"" | awk -F"[:,]" "{s+=\$2} END {print s+0}")
stalled=$(cat "$out"/run-*.json | grep -o "\"misses_in_stalls\": *[0-9]*" | awk -F: "{s+=\$2} END {print s+0}")
steal=$(cat "$out"/run-*.json | grep -o '"steal_ms": *[0-9.]*' | awk -F: '{s+=$2} END {printf "%.0f", s}')
echo "$runs runs under $kind load of $load jobs: $bad failed or stalled; deadline misses $misses, of them $stalled in machine-wide stalls; hypervisor steal $steal ms in all; files in $out"
if [ -n "$cycpid" ]; then
  kill -INT "$cycpid" 2>/dev/null; wait "$cycpid" 2>/dev/null; cycpid=
  # Histogram lines: latency in µs, then one count per CPU thread.
  awk '/^[0-9]/ { for (c = 2; c <= NF; c++) { h[$1 + 0] += $c; n += $c; if ($1 > 250) a += $c;
         if ($1 > 1000) b += $c; if ($1 > 10000) d += $c; if ($c > 0 && $1 > mx) mx = $1 } }
       /Overflows/ { for (c = 4; c <= NF; c++) o += $c }
       END { for (v = 0; v <= 30000; v++) { s += h[v]; if (!p50 && s >= 0.5 * n) p50 = v; if (!p99 && s >= 0.99 * n) p99 = v }
             printf "cyclictest (FIFO 99, every CPU, 1 ms): %d wake-ups, p50 %d us, p99 %d us, %d > 250 us, %d > 1 ms, %d > 10 ms, worst %d us%s\n",
             n, p50, p99, a, b, d, mx, (o > 0 ? ", and " o " above 30 ms" : "") }' "$out/cyclictest.txt"
fi
[ "$bad" -eq 0 ]
