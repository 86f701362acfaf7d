#!/usr/bin/env bash
# reblendd driving lwr-sim over one FRI link: the robot-side answer rate and the round
# trip (measurement sent → answer received) from lwr-sim's own histograms.
# Both processes SCHED_FIFO (root); a movement runs.
#   usage: [SIM_SPIN=300us] [BRIDGE_SPIN=300us] [SIM_CPU=0] [DAEMON_CPU=1] scripts/bench-fri.sh [SECONDS=10] [OUT_DIR=target/bench-fri] [LINK=iceoryx2-board|fri-udp]
# SIM_SPIN / BRIDGE_SPIN: lwr-sim's realtime.spin and reblendd's robot.spin (default 0us).
# SIM_CPU / DAEMON_CPU: lwr-sim's and reblendd's realtime.cpu (default -1: any CPU).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-10}
out=${2:-target/bench-fri}
link=${3:-iceoryx2-board}
mkdir -p "$out"
cargo build --release --quiet
bin=target/release
free_port() { python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
port=$(free_port)
krc=$(free_port)
inst="benchfri-$$"
cat > "$out/reblendd.toml" <<TOML
[loop]
pacing = "robot"
[robot]
link = "$link"
fri_address = "127.0.0.1:$port"
krc_address = "127.0.0.1:$krc"
allow_unprivileged_port = true
spin = "${BRIDGE_SPIN:-0us}"
[realtime]
fifo_priority = 80
lock_memory = true
cpu = ${DAEMON_CPU:--1}
TOML
cat > "$out/lwr-sim.toml" <<TOML
[fri]
link = "$link"
remote = "127.0.0.1:$port"
bind = "127.0.0.1:$krc"
[realtime]
fifo_priority = 79
spin = "${SIM_SPIN:-0us}"
cpu = ${SIM_CPU:--1}
[stats]
dir = "$out/sim-stats"
TOML
"$bin/reblend" fit --demos config/reach/manifest.toml --basis 30 --out "$out/model.json" >/dev/null
"$bin/reblendd" --config "$out/reblendd.toml" --instance "$inst" --model "$out/model.json" --stats-dir "$out/stats" 2> "$out/reblendd.log" &
dpid=$!
trap 'kill $dpid 2>/dev/null || true' EXIT
sleep 0.3
steal0=$(awk '/^cpu /{print $9}' /proc/stat)
"$bin/lwr-sim" --config "$out/lwr-sim.toml" --instance "$inst" --seconds "$secs" > "$out/sim.out" 2> "$out/sim.log" &
spid=$!
"$bin/reblend" state 0.8,0.6 --instance "$inst" >/dev/null
for _ in $(seq 50); do "$bin/reblend" start --instance "$inst" >/dev/null 2>&1 && break; sleep 0.1; done
wait $spid
# Time the hypervisor kept this VM's vCPUs from running while they were runnable (steal,
# /proc/stat, in USER_HZ ticks): a noisy host shows here, not in our code.
steal=$(( ($(awk '/^cpu /{print $9}' /proc/stat) - steal0) * 1000 / $(getconf CLK_TCK) ))
"$bin/reblend" shutdown --instance "$inst" >/dev/null || true
wait $dpid || true
trap - EXIT
python3 - "$out" "$link" "$steal" <<'PY'
import sys, pathlib
out = pathlib.Path(sys.argv[1])
summary = (out / "sim.out").read_text().split()
kv = dict(zip(summary[::2], summary[1::2]))
rows = []
for l in (out / "sim-stats/answer_latency.hgrm").read_text().splitlines()[2:]:
    f = l.split()
    if len(f) >= 3 and not l.startswith("#"):
        rows.append((float(f[0]), float(f[1])))
def p(q):
    return next((v for v, pp in rows if pp >= q), rows[-1][0])
print(f"link: {sys.argv[2]}")
print(f"| answer rate | round trip p50 | p99 | p99.9 | max | cycles | steal |")
print(f"|---|---|---|---|---|---|---|")
print(f"| {float(kv['answer_rate']):.4f} | {p(.5):.0f} µs | {p(.99):.0f} µs | {p(.999):.0f} µs | {rows[-1][0]:.0f} µs | {kv['cycles']} | {sys.argv[3]} ms |")
print()
print("lwr-sim transitions:")
for l in (out / "sim.log").read_text().splitlines():
    if "(quality" in l:
        print("  " + l)
PY
