#!/usr/bin/env bash
# Regenerates docs/foxglove/screenshot.png: the pouring demo watched live through
# `reblend view` in Lichtblick (Foxglove's open-source fork) with the layout
# docs/foxglove/reblend-layout.json, in headless Chromium with software GL.
#
# usage: scripts/foxglove-screenshot.sh LICHTBLICK_SRC [OUT_PNG]
#   LICHTBLICK_SRC  a checkout of github.com/lichtblick-suite/lichtblick at tag v1.18.0
#                   (copied, not changed; the build, ~1.3 GB, goes to $WORK)
# Needs node ≥ 20 with corepack, chromium (Debian: apt-get install chromium), and the
# registry. Takes ~5 min the first time (install and build), ~1 min after.
#
# Lichtblick 1.18.0 offers the protocol only under its old name, `foxglove.websocket.v1`,
# as viewers built before Foxglove's SDK do: the view's front door lets it in.
# Two changes to it before it is built, neither to what it shows:
# - @mcap/core 2.1.6 and a git dependency of the desktop build are replaced by registry
#   versions (2.1.7, @electron/node-gyp 10.2.0-electron.1), for mirrors that lack them;
# - the type check beside webpack (ForkTsChecker) is dropped: it only slows the build.
# (1.18.0, not a newer tag: its dependencies are all on the registry mirror this project
# builds with.)
set -euo pipefail
SRC=${1:?usage: $0 LICHTBLICK_SRC [OUT_PNG]}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=${2:-$ROOT/docs/foxglove/screenshot.png}
WORK=${WORK:-/tmp/reblend-lichtblick}
export COREPACK_ENABLE_DOWNLOAD_PROMPT=0 COREPACK_NPM_REGISTRY=${COREPACK_NPM_REGISTRY:-https://registry.npmjs.org}
export ELECTRON_SKIP_BINARY_DOWNLOAD=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 HUSKY=0 TS_NODE_TRANSPILE_ONLY=1
command -v chromium >/dev/null || { echo "chromium is not installed (apt-get install chromium)" >&2; exit 1; }
grep -q '"version": "1.18.0"' "$SRC/package.json" || { echo "$SRC is not Lichtblick 1.18.0" >&2; exit 1; }

if [ ! -f "$WORK/web/.webpack/index.html" ]; then
  echo "== building Lichtblick 1.18.0 in $WORK"
  rm -rf "$WORK" && mkdir -p "$WORK" && cp -a "$SRC/." "$WORK/"
  cd "$WORK"
  corepack enable
  python3 - <<'PY'
import json
p = json.load(open("package.json"))
p["resolutions"].update({"@mcap/core": "2.1.7", "@electron/node-gyp": "10.2.0-electron.1"})
json.dump(p, open("package.json", "w"), indent=2)
s = open("packages/suite-base/webpack.ts").read()
a = s.index("      new ForkTsCheckerWebpackPlugin({")
b = s.index("      }),\n    ],\n    node:")
open("packages/suite-base/webpack.ts", "w").write(s[:a] + s[b + len("      }),\n"):])
PY
  yarn install
  yarn web:build:dev
fi

cd "$ROOT"
cargo build --release --quiet
RUN=$(mktemp -d)
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true; done; rm -rf "$RUN"; }
trap cleanup EXIT
# Waits for "$2<port>" in file $1 and prints the port.
port_of() {
  for _ in $(seq 100); do
    if grep -q "$2" "$1" 2>/dev/null; then grep -o "$2[0-9]*" "$1" | head -1 | sed 's/.*://'; return; fi
    sleep 0.2
  done
  echo "no '$2' in $1: $(cat "$1")" >&2; exit 1
}
APP_PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
python3 -m http.server "$APP_PORT" --bind 127.0.0.1 --directory "$WORK/web/.webpack" > "$RUN/http.log" 2>&1 &
PIDS+=($!)
INSTANCE=shot$$
./target/release/reblend view --instance "$INSTANCE" --port 0 --seconds 300 2> "$RUN/view.log" &
PIDS+=($!)
VIEW_PORT=$(port_of "$RUN/view.log" "ws://127.0.0.1:")
LICHTBLICK_DIR=$WORK timeout 300 node scripts/foxglove-shot.mjs "http://127.0.0.1:$APP_PORT" "ws://127.0.0.1:$VIEW_PORT" \
  docs/foxglove/reblend-layout.json "$OUT" "$RUN/ready" "$RUN/done" 2> "$RUN/shot.log" &
SHOT=$!
for _ in $(seq 120); do [ -e "$RUN/ready" ] && break; kill -0 $SHOT 2>/dev/null || break; sleep 0.5; done
[ -e "$RUN/ready" ] || { echo "Lichtblick did not load the layout: $(cat "$RUN/shot.log")" >&2; exit 1; }
echo "== the pouring demo, watched (lwr-sim tolerant: the browser's software rendering loads the machine)"
./target/release/reblend demo --task pour --tolerant --instance "$INSTANCE" --dir "$RUN/demo" | grep -E "^  (poured|[0-9]+ ticks)"
touch "$RUN/done"
wait $SHOT || { echo "the screenshot failed: $(cat "$RUN/shot.log")" >&2; exit 1; }
echo "wrote $OUT"
