#!/usr/bin/env bash
# The ROS 2 bridge's latency (issue 40), one command: an env update from a Cyclone DDS peer
# in another network namespace → the first setpoint using it, against the same updates
# from a local iceoryx2 client (tests/online/ros2/bench.rs). Needs root (network
# namespaces of its own; no DDS packet reaches the host's interfaces) and a Python with
# cyclonedds (made here in target/ddsenv). Waits (at most 30 min) for the 1-minute load
# to drop below 1, since other work on a 2-core host would be measured too, and measures
# nothing if it does not (REBLEND_BENCH_ANY_LOAD=1 measures anyway). Writes
# docs/bench/runs/<date>-ros2-bridge/ (README.md with the table, the .counts histograms).
set -euo pipefail
cd "$(dirname "$0")/.."
out="docs/bench/runs/$(date -u +%F)-ros2-bridge"
if [ ! -x target/ddsenv/bin/python ]; then
  python3 -m venv target/ddsenv
  target/ddsenv/bin/pip install --quiet --disable-pip-version-check cyclonedds==11.0.1
fi
cargo build --release --quiet
cargo test --release --quiet --no-run -p reblend-tests --test online
idle=0
for _ in $(seq 360); do
  load=$(cut -d' ' -f1 /proc/loadavg)
  if awk -v l="$load" 'BEGIN { exit !(l < 1.0) }'; then idle=1; break; fi
  echo "waiting for the 1-minute load ($load) to drop below 1"
  sleep 5
done
if [ "$idle" = 0 ] && [ "${REBLEND_BENCH_ANY_LOAD:-0}" != 1 ]; then
  echo "the host never became idle in 30 min: nothing measured (REBLEND_BENCH_ANY_LOAD=1 to measure anyway)" >&2
  exit 1
fi
REBLEND_CYCLONEDDS_PYTHON="$PWD/target/ddsenv/bin/python" REBLEND_ROS2_BENCH_OUT="$PWD/$out" \
  cargo test --release --quiet -p reblend-tests --test online ros2_bridge_latency -- --ignored --nocapture
echo "written: $out/README.md"
