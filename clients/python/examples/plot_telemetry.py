"""Plot a telemetry recording of moving_target.py --record: q, the strongest weight and
the joint setpoints over time. Needs matplotlib (`pip install clients/python[plot]`).

    python examples/plot_telemetry.py run.jsonl --out run.png
"""

import argparse
import json

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording")
    p.add_argument("--out", default="telemetry.png")
    a = p.parse_args()
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise SystemExit("plotting needs matplotlib: pip install 'clients/python[plot]'")
    rows = [json.loads(line) for line in open(a.recording)]
    rows = [r for r in rows if r["q"] and r["setpoint"]]  # from the first applied state on
    if not rows:
        raise SystemExit(f"{a.recording}: no sample with a state")
    t = np.array([r["t"] for r in rows])
    q = np.array([r["q"] for r in rows])
    sp = np.array([r["setpoint"] for r in rows])
    w = np.array([r["weights"][0][1] if r["weights"] else 0.0 for r in rows])
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 8))
    ax[0].plot(t, q)
    ax[0].set_ylabel("q")
    ax[1].plot(t, w)
    ax[1].set_ylabel("strongest weight")
    ax[2].plot(t, sp)
    ax[2].set_ylabel("setpoint [rad]")
    ax[2].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(a.out, dpi=100)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
