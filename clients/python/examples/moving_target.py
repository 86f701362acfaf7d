"""Stream a moving table target at 10 Hz (the paper's update rate) while the arm reaches.

    reblendd --instance demo &                                  # or any running daemon
    reblend fit --task reach-standin --out /tmp/standin.json    # a 7-DoF model
    python examples/moving_target.py --instance demo --model /tmp/standin.json

Prints the state, phase and strongest weights as the target moves, and the counters at
the end. Telemetry can be recorded for plot_telemetry.py with --record FILE.
"""

import argparse
import json
import math
import time

import reblend


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--instance", default="default")
    p.add_argument("--model", help="model file for the daemon to load (default: keep its model)")
    p.add_argument("--seconds", type=float, default=20.0, help="longest run [s]")
    p.add_argument("--record", help="write every status sample as a JSON line to this file")
    a = p.parse_args()

    d = reblend.Daemon(a.instance)
    if a.model:
        print(d.load(a.model))
    target = lambda t: [0.65 + 0.3 * (0.5 - 0.5 * math.cos(0.4 * t)), 0.6 + 0.08 * math.sin(0.9 * t)]
    d.state(target(0.0))
    print(d.start())
    record = open(a.record, "w") if a.record else None
    t0 = time.monotonic()
    next_update = t0
    samples = d.telemetry()
    while True:
        now = time.monotonic()
        if now >= next_update:
            d.publish(target(now - t0))  # 10 Hz, on an absolute schedule
            next_update += 0.1
        s = next(samples)
        if record:
            record.write(json.dumps({"t": now - t0, "state": s.state, "phase": s.phase, "q": s.q.tolist(),
                                     "setpoint": s.setpoint.tolist(),
                                     "weights": [[w.index, w.weight] for w in s.weights]}) + "\n")
        if s.tick % 500 < 20:
            top = " ".join(f"#{w.index}:{w.weight:.2f}" for w in s.weights[:3])
            print(f"t = {now - t0:5.1f} s  {s.state:<8} phase {s.phase:.2f}  q = {s.q.round(3).tolist()}  weights {top}")
        if s.state in ("done", "fault") or now - t0 > a.seconds:
            break
    s = d.status()
    print(f"{s.state}: {s.env_received} updates received = {s.env_applied} applied + {s.env_rejected} rejected"
          f" + {s.env_superseded} superseded; last fault: {s.last_fault.description}")


if __name__ == "__main__":
    main()
