"""The Python client against a real reblendd on loopback.

Each test starts its own daemon with its own --instance and temporary directory, and kills
and waits on it at the end (with a deadline). The binaries come from $REBLEND_BIN_DIR
(default: the repository's target/release, which `cargo build --release` makes).
"""

import ctypes
import dataclasses
import itertools
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import iceoryx2 as iox2
import pytest

import reblend
from reblend import _schema as S
from reblend.client import command_service

REPO = Path(__file__).resolve().parents[3]
BIN = Path(os.environ.get("REBLEND_BIN_DIR", REPO / "target" / "release"))
_COUNTER = itertools.count()


def unique_instance(tag: str) -> str:
    return f"py{os.getpid()}-{tag}-{next(_COUNTER)}"


def wait_until(what, predicate, within=30.0, every=0.05):
    deadline = time.monotonic() + within
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {within} s waiting for {what}")
        time.sleep(every)


class Reblendd:
    """A reblendd of its own instance, in `directory`; killed and reaped at the end."""

    def __init__(self, directory: Path, tag: str):
        self.instance = unique_instance(tag)
        self.log = directory / "reblendd.log"
        self.proc = subprocess.Popen(
            [str(BIN / "reblendd"), "--instance", self.instance, "--stats-dir", str(directory / "stats")],
            cwd=directory,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=open(self.log, "w"),
        )

        def up():
            try:
                return reblend.Daemon(self.instance).status() is not None
            except reblend.ReblendError:
                assert self.proc.poll() is None, f"reblendd exited: {self.log.read_text()}"
                return False

        wait_until("reblendd to answer", up, within=20.0, every=0.1)

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


@pytest.fixture
def model(tmp_path) -> Path:
    path = tmp_path / "standin.json"
    subprocess.run(
        [str(BIN / "reblend"), "fit", "--task", "reach-standin", "--out", str(path)],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return path


@pytest.fixture
def daemon(tmp_path, request):
    d = Reblendd(tmp_path, request.node.name[:20].replace("_", "-"))
    yield d
    d.close()


def test_load_state_start_run_to_done_and_shut_down(daemon, model):
    d = reblend.Daemon(daemon.instance)
    assert d.status().state == "idle"
    assert d.load(str(model)) == "model swapped in"
    d.state([0.8, 0.6])
    assert d.start() == "running"
    done = wait_until("Done", lambda: (s := d.status()).state == "done" and s)
    assert done.model_generation == 1 and done.faults == 0 and done.rt_allocations == 0
    assert done.q.tolist() == [0.8, 0.6] and done.setpoint.shape == (7,)
    assert done.last_fault.code == "none"
    # Home: back to the blend's start pose, within the limits, then ready.
    assert d.home() == "homing"
    home = wait_until("Ready", lambda: (s := d.status()).state == "ready" and s)
    assert home.faults == 0
    # The homing path stays within the limits on its own: the limiter does not act, unless
    # the host stalled the loop past a period (a long tick's average velocity then differs
    # from the next tick's by more than one period's acceleration, and limiting is right).
    if home.missed_periods == done.missed_periods:
        assert home.limited_ticks == done.limited_ticks
    assert d.shutdown() == "shutting down"
    assert daemon.proc.wait(timeout=15) == 0


def test_a_refused_state_and_refused_commands_raise_with_the_daemons_reason(daemon, model):
    d = reblend.Daemon(daemon.instance)
    with pytest.raises(reblend.Refused) as e:
        d.start()
    assert e.value.code == reblend.ReplyCode.REFUSED and e.value.reason == "no model loaded"
    d.load(str(model))
    with pytest.raises(reblend.Rejected) as e:
        d.state([50.0, 0.6])
    assert e.value.reason == "outside the model's state bounds"
    with pytest.raises(reblend.Rejected) as e:
        d.state([0.8, 0.6, 0.1])
    assert e.value.reason == "wrong dimension"
    with pytest.raises(reblend.Refused) as e:
        d.set_alpha_s(-1.0)
    assert e.value.code == reblend.ReplyCode.BAD_REQUEST and "alpha_s" in e.value.reason
    with pytest.raises(reblend.Refused) as e:
        d.start()
    assert e.value.reason == "no environment state received yet"
    with pytest.raises(reblend.Refused) as e:
        d.home()
    assert e.value.reason == "no environment state received yet"
    s = d.status()
    assert s.env_rejected == 2 and s.env_received == s.env_applied + s.env_rejected + s.env_superseded


def test_a_stream_of_100_states_at_100_hz_is_counted_exactly(daemon, model):
    d = reblend.Daemon(daemon.instance)
    d.load(str(model))
    states = [[0.7 + 0.002 * k, 0.6] for k in range(100)]
    r = d.stream(states, rate_hz=100.0)
    assert r.sent == 100 and r.received == 100 and r.dropped == 0
    assert r.received == r.applied + r.rejected + r.superseded
    assert r.rejected == 0
    s = d.status()
    assert s.env_received == s.env_applied + s.env_rejected + s.env_superseded


def test_telemetry_is_read_as_status_samples(daemon, model):
    d = reblend.Daemon(daemon.instance)
    d.load(str(model))
    d.state([0.9, 0.55])
    d.start()
    samples = list(itertools.islice(d.telemetry(), 10))
    ticks = [s.tick for s in samples]
    assert ticks == sorted(ticks) and ticks[-1] > ticks[0]
    assert all(s.setpoint.shape == (7,) for s in samples)
    assert any(s.state == "running" for s in samples)
    assert all(abs(sum(w.weight for w in s.weights)) <= 1.0 + 1e-9 for s in samples)


def test_status_json_has_the_dataclass_fields_and_values(daemon, model):
    d = reblend.Daemon(daemon.instance)
    d.load(str(model))
    out = subprocess.run(
        [str(BIN / "reblend"), "status", "--json", "--instance", daemon.instance],
        check=True,
        capture_output=True,
        text=True,
        timeout=30,
    ).stdout
    j = json.loads(out)
    fields = {f.name for f in dataclasses.fields(reblend.Status)}
    assert set(j) == fields
    s = d.status()
    assert (j["state"], j["model_generation"], j["last_fault"]["code"]) == (s.state, s.model_generation, "none")
    assert set(j["last_fault"]) == {f.name for f in dataclasses.fields(reblend.LastFault)}


def test_no_daemon_and_a_daemon_that_does_not_answer_are_different_errors():
    with pytest.raises(reblend.NotRunning) as e:
        reblend.Daemon(unique_instance("nobody"))
    assert "is running" in str(e.value)
    # A command service whose server never receives: a hung daemon.
    instance = unique_instance("hung")
    node = iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
    service = command_service(node.service_builder(iox2.ServiceName.new(f"reblend/{instance}/command"))).create()
    server = service.server_builder().create()
    d = reblend.Daemon(instance)
    t0 = time.monotonic()
    with pytest.raises(reblend.NotAnswering) as e:
        d.status()
    took = time.monotonic() - t0
    assert "is not answering" in str(e.value)
    # The service's only server is this test's node, not a reblendd's.
    assert "no reblendd process holds the instance" in str(e.value)
    assert took >= reblend.ANSWER_TIMEOUT  # it waited its deadline, not less
    del server


def test_the_awake_clock_counts_a_long_gap_as_one_step():
    # A gap longer than AWAKE_STEP_MAX (the process was not running) counts that much, so a
    # host that paused the machine for seconds does not use up a request's deadline.
    from reblend.client import AWAKE_STEP_MAX, AwakeClock

    c = AwakeClock()
    time.sleep(3 * AWAKE_STEP_MAX)
    assert c.tick() == pytest.approx(AWAKE_STEP_MAX, abs=1e-12)
    time.sleep(0.005)
    w = c.tick() - AWAKE_STEP_MAX
    assert 0.005 <= w <= AWAKE_STEP_MAX


class WrongRequest(ctypes.Structure):
    """A `reblend::Request` of another layout, as an older or newer daemon might have."""

    _fields_ = [("schema", ctypes.c_uint32), ("code", ctypes.c_uint32), ("id", ctypes.c_uint64)]

    @staticmethod
    def type_name() -> str:
        return "reblend::Request"


def test_a_daemon_of_other_payload_types_is_refused_naming_both():
    instance = unique_instance("mismatch")
    node = iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
    service = (
        node.service_builder(iox2.ServiceName.new(f"reblend/{instance}/command"))
        .request_response(WrongRequest, S.Reply)
        .create()
    )
    server = service.server_builder().create()
    with pytest.raises(reblend.TypeMismatch) as e:
        reblend.Daemon(instance)
    message = str(e.value)
    assert "reblend::Request (16 B, align 8)" in message, message  # the daemon's
    assert f"reblend::Request ({S.Request.SIZE} B, align 8)" in message, message  # ours
    del server


def test_the_generated_module_is_what_the_rust_definitions_generate():
    generated = REPO / "clients" / "python" / "reblend" / "_schema.py"
    r = subprocess.run(
        [str(BIN / "reblend"), "schema", "--python", "--check", str(generated)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 0, r.stderr
    S.check_layouts()


def test_sigterm_ends_the_daemon_cleanly(daemon):
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.proc.wait(timeout=15) == 0


def test_a_recording_opens_in_the_independent_mcap_reader_with_the_counts_the_daemon_reports(daemon, model, tmp_path):
    from mcap.reader import make_reader

    d = reblend.Daemon(daemon.instance)
    d.load(str(model))
    d.state([0.7, 0.55])
    applied_before = d.status().env_applied
    path = tmp_path / "run.mcap"
    assert d.record_start(str(path)).startswith("recording to")
    assert d.status().recording
    d.start()
    d.stream([[0.7 + 0.003 * k, 0.55 + 0.001 * k] for k in range(60)], rate_hz=50.0)
    wait_until("Done", lambda: d.status().state == "done", within=60.0)
    reply = d.record_stop()
    assert "0 events lost" in reply
    # "recorded to FILE: /reblend/session 1, /reblend/model 1, ..., Foxglove 1439; 0 events lost"
    reported = {}
    for part in reply.split(": ", 1)[1].split(";")[0].split(", "):
        topic, count = part.rsplit(" ", 1)
        reported[topic] = int(count)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts.get(i, 0) for i, c in summary.channels.items()}
    foxglove = ["/tf", "/reblend/weights", "/reblend/joints", "/reblend/log"]
    assert {t: n for t, n in counts.items() if t not in foxglove} == {t: n for t, n in reported.items() if t != "Foxglove"}
    assert reported["Foxglove"] == sum(counts[t] for t in foxglove)
    assert set(counts) == {
        "/reblend/session", "/reblend/model", "/reblend/command", "/reblend/env", "/reblend/tick",
        "/tf", "/reblend/weights", "/reblend/joints", "/reblend/log",
    }
    # Foxglove's schemas, so its 3D and Log panels show the recording as the live view.
    names = {summary.schemas[c.schema_id].name: c.topic for c in summary.channels.values()}
    assert names["foxglove.FrameTransforms"] == "/tf" and names["foxglove.Log"] == "/reblend/log"
    assert counts["/tf"] >= counts["/reblend/tick"] // 20 > 0
    # Log times on the wall clock, in this century, never going back.
    with open(path, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times[0] > 946_684_800 * 10**9 and all(a <= b for a, b in zip(times, times[1:]))
    # Every update applied while recording (60 sent; one superseded by the next in the same
    # tick is not applied, hence not recorded).
    assert counts["/reblend/env"] == d.status().env_applied - applied_before > 0
    assert counts["/reblend/command"] == 1 and counts["/reblend/tick"] > 1000
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    # Every message is JSON a plotting tool can read without reblend.
    with open(path, "rb") as f:
        ticks = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages(topics=["/reblend/tick"])]
    assert len(ticks) == counts["/reblend/tick"] and len(ticks[-1]["setpoint"]) == 7
    assert ticks[-1]["state"] == "done" and {"index", "now", "target"} <= set(ticks[-1]["weights"])


def test_stop_goes_over_the_stop_socket_while_every_command_connection_is_held(daemon):
    """A process holding every connection of the command service cannot keep a stop out:
    `Daemon.stop` sends it as a datagram to the daemon's stop socket first."""
    held = []
    try:
        while True:  # as many clients as the command service takes
            d = reblend.Daemon(daemon.instance)
            d.status()
            held.append(d)
            if len(held) > 64:
                break
    except reblend.ReblendError:
        pass
    assert 8 <= len(held) <= 64, f"the command service took {len(held)} clients"
    with pytest.raises(reblend.ReblendError):
        reblend.Daemon(daemon.instance).status()
    # Idle: the daemon's own refusal comes back over the socket (no connection needed),
    # with its reason; `stop` takes that path first.
    from reblend.client import _stop_by_datagram

    with pytest.raises(reblend.Refused) as e:
        _stop_by_datagram(daemon.instance)
    assert e.value.code == reblend.ReplyCode.REFUSED and e.value.reason == "not running"
    with pytest.raises(reblend.Refused) as e:
        held[0].stop()
    assert e.value.reason == "not running"
    assert _stop_by_datagram(unique_instance("nobody")) is None, "no daemon: no socket, no answer"
