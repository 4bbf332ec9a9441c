#!/usr/bin/env bash
# Which system calls the control processes make in their periods: one real-time thesis run
# under `strace -f`, then a tally per process of the middle 80 % of its calls (set-up and
# the Stop hand-over excluded). Issue 10 item 3: a period may only wait (ppoll), drain or
# signal its event socket (recvfrom, sendto), spin (sched_yield) and read the clock (vDSO,
# invisible to strace).
#
#   scripts/strace-periods.sh [extra lasso run options]
set -euo pipefail
cd "$(dirname "$0")/.."
exe=${LASSO:-build/release/lasso}
command -v strace >/dev/null || { echo "strace missing: apt-get install strace" >&2; exit 2; }
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
strace -f -qq -o "$out/trace" "$exe" run --mode realtime --no-record --json "$@" >"$out/run.json"
python3 - "$out" <<'PY'
import collections, json, re, sys
out = sys.argv[1]
run = json.load(open(f"{out}/run.json"))
n = run["n_agents"]
names = [f"agent:{i + 1}" for i in range(n)] + ["target", "fusion"]
calls = collections.defaultdict(list)
for line in open(f"{out}/trace"):
    m = re.match(r"(\d+)\s+(\w+)\(", line)
    if m:
        calls[int(m.group(1))].append(m.group(2))
steps = run["steps"]
print(f"outcome {run['outcome']}, {steps} ticks; system calls per tick in the periods:")
for pid, name in zip(run["child_pids"], names):
    c = calls[pid]
    mid = collections.Counter(c[len(c) // 10 : len(c) * 9 // 10])
    ticks = steps * 0.8
    print(f"  {name:<8} " + ", ".join(f"{k} {v / ticks:.2f}" for k, v in mid.most_common()))
PY
