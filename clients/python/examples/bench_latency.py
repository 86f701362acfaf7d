"""Env update → setpoint latency of the Python client beside the Rust client's, in one run.

One reblendd (loopback robot, timer-paced, the reaching stand-in model kept moving), then
alternating windows: the Rust client (`reblend state --from CSV --rate R`) or this Python
client streams q at R Hz for --seconds; after each window the daemon writes its
`env_to_setpoint.hgrm` (its own measurement: from the update's CLOCK_MONOTONIC stamp, set
by the client at publish, to the first setpoint that used it) and resets it.

    python clients/python/examples/bench_latency.py --bin-dir target/release --rounds 3

Prints one line per window and a summary table (p50 / p99 / max in µs).
"""

import argparse
import itertools
import os
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import reblend


def percentiles(hgrm: Path) -> dict:
    """p50, p99 and max [µs] of an HdrHistogram percentile file."""
    rows = []
    for line in hgrm.read_text().splitlines():
        parts = line.split()
        if len(parts) == 4 and not line.startswith("#"):
            try:
                rows.append((float(parts[0]), float(parts[1])))
            except ValueError:
                pass
    at = lambda p: next(v for v, q in rows if q >= p)
    return {"p50": at(0.5), "p99": at(0.99), "max": rows[-1][0], "n": len(rows)}


def keep_moving(d: reblend.Daemon, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            if d.status().state in ("ready", "done"):
                d.start()
        except reblend.ReblendError:
            pass
        stop.wait(0.05)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bin-dir", default="target/release")
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()
    bin_dir = Path(a.bin_dir).resolve()
    work = Path(tempfile.mkdtemp(prefix="reblend-pybench-"))
    model = work / "standin.json"
    subprocess.run([str(bin_dir / "reblend"), "fit", "--task", "reach-standin", "--out", str(model)], check=True,
                   capture_output=True)
    instance = f"pybench-{os.getpid()}"
    log = open(work / "reblendd.log", "w")
    daemon = subprocess.Popen([str(bin_dir / "reblendd"), "--instance", instance, "--model", str(model),
                               "--stats-dir", str(work / "stats")], stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                d = reblend.Daemon(instance)
                d.status()
                break
            except reblend.ReblendError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        n = int(a.rate * a.seconds)
        path = lambda k: [0.65 + 0.3 * (0.5 - 0.5 * __import__("math").cos(0.4 * k / a.rate)), 0.6]
        csv = work / "q.csv"
        csv.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in (path(k) for k in range(n))))
        d.state(path(0))
        stop = threading.Event()
        keeper = threading.Thread(target=keep_moving, args=(d, stop), daemon=True)
        keeper.start()
        time.sleep(0.5)
        results = {"rust": [], "python": []}
        for r, client in itertools.product(range(a.rounds), ("rust", "python")):
            d.write_stats(reset=True)
            t0 = time.monotonic()
            if client == "rust":
                subprocess.run([str(bin_dir / "reblend"), "state", "--from", str(csv), "--rate", str(a.rate),
                                "--instance", instance], check=True, capture_output=True, timeout=a.seconds + 30)
            else:
                d.stream((path(k) for k in range(n)), rate_hz=a.rate)
            took = time.monotonic() - t0
            d.write_stats(reset=True)
            pc = percentiles(work / "stats" / "env_to_setpoint.hgrm")
            results[client].append(pc)
            print(f"round {r} {client:>6}: {n} updates in {took:.1f} s; env → setpoint p50 {pc['p50']:.1f} µs, "
                  f"p99 {pc['p99']:.1f} µs, max {pc['max']:.1f} µs")
        stop.set()
        keeper.join(timeout=5)
        print(f"\n| client | windows | p50 [µs] (median of windows) | p99 [µs] | max [µs] |\n|---|---|---|---|---|")
        for client, rows in results.items():
            med = lambda k: statistics.median(x[k] for x in rows)
            print(f"| {client} | {len(rows)} × {a.seconds:g} s at {a.rate:g} Hz | {med('p50'):.1f} | {med('p99'):.1f} "
                  f"| {max(x['max'] for x in rows):.1f} |")
        d.shutdown()
        daemon.wait(timeout=15)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(timeout=10)


if __name__ == "__main__":
    main()
