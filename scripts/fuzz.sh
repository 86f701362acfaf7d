#!/usr/bin/env bash
# Coverage-guided fuzzing of every decoder of outside bytes (cargo-fuzz, libFuzzer).
# Seeds each corpus from the shipped files, runs each target for SECONDS, two at a time,
# and prints one line per target: runs executed, coverage, corpus size, crashes.
#   usage: scripts/fuzz.sh [SECONDS=60] [TARGET...]
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). A crash leaves
# its input in fuzz/artifacts/TARGET/; turn it into a regression test.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(env_payload command_payload fri_frames daemon_config sim_config model_json demo_csv manifest recording)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz
cargo +nightly fuzz build >/dev/null 2>&1 || cargo +nightly fuzz build
seed() { mkdir -p "fuzz/corpus/$1"; cp "${@:2}" "fuzz/corpus/$1/" 2>/dev/null || true; }
seed daemon_config config/reblendd.toml
seed sim_config config/lwr-sim.toml
seed demo_csv config/reach/reach_00.csv config/reach/reach_07.csv
seed manifest config/reach/manifest.toml
# Real recordings (`reblend record` of a short run, and the same cut short by a kill).
seed recording fuzz/seeds/recording/*.mcap
mkdir -p fuzz/corpus/model_json
[ -f fuzz/corpus/model_json/standin.json ] ||
    cargo run --release --quiet --bin reblend -- fit --task reach-standin --out fuzz/corpus/model_json/standin.json >/dev/null
mkdir -p fuzz/logs
run() {
    local t=$1
    mkdir -p "fuzz/corpus/$t"
    if cargo +nightly fuzz run "$t" "fuzz/corpus/$t" -- -max_total_time="$secs" -rss_limit_mb=2048 > "fuzz/logs/$t.log" 2>&1; then
        status=ok
    else
        status="CRASH (see fuzz/logs/$t.log, fuzz/artifacts/$t/)"
    fi
    local last
    last=$(grep -E '^#[0-9]+' "fuzz/logs/$t.log" | tail -1 || true)
    local runs
    runs=$(grep -oE 'Done [0-9]+ runs' "fuzz/logs/$t.log" | grep -oE '[0-9]+' || echo "?")
    echo "$t: $status; $runs runs in ${secs} s; last: $last; corpus $(ls "fuzz/corpus/$t" | wc -l) inputs"
}
for ((i = 0; i < ${#targets[@]}; i += 2)); do
    run "${targets[i]}" &
    [ $((i + 1)) -lt ${#targets[@]} ] && run "${targets[i + 1]}" &
    wait
done
