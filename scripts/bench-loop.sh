#!/usr/bin/env bash
# The 1 kHz loop against the machine's floor: cyclictest, then reblendd with the same
# priority and interval for the same duration, a client streaming q at 10 Hz (the paper's
# rate). Prints a markdown table of wake-up latency percentiles. Needs root (SCHED_FIFO,
# mlockall) and installs rt-tests from Debian if cyclictest is missing.
#   usage: scripts/bench-loop.sh [SECONDS=60] [OUT_DIR=target/bench-loop]
#   EXTRA_TOML='[loop]\nenv_poll = "1ms"' adds lines to the daemon's config (a [loop] table, say).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
out=${2:-target/bench-loop}
mkdir -p "$out"
if ! command -v cyclictest >/dev/null; then
  echo "installing rt-tests (cyclictest)…" >&2
  apt-get update -qq >/dev/null && apt-get install -y -qq rt-tests >/dev/null
fi
cargo build --release --quiet
bin=target/release

echo "== cyclictest -m -p 80 -i 1000 -D $secs" >&2
cyclictest -m -p 80 -i 1000 -D "$secs" -q -h 20000 --histfile="$out/cyclictest.hist" > "$out/cyclictest.txt"

echo "== reblendd, SCHED_FIFO 80 + mlockall, $secs s" >&2
inst="bench-$$"
cat > "$out/reblendd.toml" <<TOML
[realtime]
fifo_priority = 80
lock_memory = true
enforce = true
${EXTRA_TOML:-}
TOML
"$bin/reblend" fit --task reach-standin --out "$out/model.json" >/dev/null
"$bin/reblendd" --config "$out/reblendd.toml" --instance "$inst" --model "$out/model.json" --stats-dir "$out/stats" 2> "$out/reblendd.log" &
pid=$!
trap 'kill $pid 2>/dev/null || true' EXIT
for _ in $(seq 100); do "$bin/reblend" status --instance "$inst" >/dev/null 2>&1 && break; sleep 0.1; done
python3 - "$secs" > "$out/q.csv" <<'PY'
import math, sys
n = int(float(sys.argv[1]) * 10)
for k in range(n):
    t = k / 10
    print(f"{0.8 + 0.15 * math.sin(0.3 * t):.4f},{0.6 + 0.08 * math.sin(0.7 * t):.4f}")
PY
"$bin/reblend" state 0.8,0.6 --instance "$inst" >/dev/null
"$bin/reblend" start --instance "$inst" >/dev/null
"$bin/reblend" state --from "$out/q.csv" --rate 10 --instance "$inst" > "$out/client.txt"
"$bin/reblend" status --instance "$inst" > "$out/status.txt"
"$bin/reblend" shutdown --instance "$inst" >/dev/null
wait $pid
trap - EXIT

python3 - "$out" <<'PY'
import sys, re, pathlib
out = pathlib.Path(sys.argv[1])
# cyclictest histogram: "us count" per line (one column per thread), '#' comments.
counts = {}
overflow = 0
for line in (out / "cyclictest.hist").read_text().splitlines():
    if line.startswith("# Histogram Overflows"):
        overflow = sum(int(x) for x in line.split(":")[1].split())
    if not line or line.startswith("#"):
        continue
    f = line.split()
    counts[int(f[0])] = counts.get(int(f[0]), 0) + sum(int(x) for x in f[1:])
maxline = [l for l in (out / "cyclictest.hist").read_text().splitlines() if l.startswith("# Max Latencies")]
cmax = max(int(x) for x in maxline[0].split(":")[1].split()) if maxline else float("nan")
total = sum(counts.values()) + overflow
def cpct(p):
    acc = 0
    for us in sorted(counts):
        acc += counts[us]
        if acc >= p * total:
            return float(us)
    return float("nan")
rows = []
for l in (out / "stats/wake_latency.hgrm").read_text().splitlines()[2:]:
    f = l.split()
    if len(f) >= 3 and not l.startswith("#"):
        rows.append((float(f[0]), float(f[1]), int(f[2])))
def rpct(p):
    for v, q, _ in rows:
        if q >= p:
            return v
    return rows[-1][0]
status = (out / "status.txt").read_text()
missed = re.search(r"missed periods (\d+)", status).group(1)
ticks = re.search(r"tick (\d+)", status).group(1)
allocs = re.search(r"RT allocations after warm-up: (\d+)", status).group(1)
print("| wake-up latency [µs] | p50 | p99 | p99.9 | max | samples |")
print("|---|---|---|---|---|---|")
print(f"| cyclictest -m -p 80 -i 1000 | {cpct(.5):.0f} | {cpct(.99):.0f} | {cpct(.999):.0f} | {cmax} | {total} |")
print(f"| reblendd (SCHED_FIFO 80, mlockall) | {rpct(.5):.1f} | {rpct(.99):.1f} | {rpct(.999):.1f} | {rows[-1][0]:.1f} | {rows[-1][2]} |")
print(f"| ratio reblendd / cyclictest | {rpct(.5)/max(cpct(.5),1):.2f} | {rpct(.99)/max(cpct(.99),1):.2f} | {rpct(.999)/max(cpct(.999),1):.2f} | {rows[-1][0]/max(cmax,1):.2f} | |")
print()
print(f"reblendd: {ticks} ticks, {missed} missed periods, {allocs} RT allocations after warm-up; cyclictest histogram overflows (> 20 ms): {overflow}")
PY
