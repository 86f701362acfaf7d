"""The Python client of reblendd, mirroring the Rust client (`src/client/mod.rs`).

The protocol: each request carries an id unique across clients; without a reply within
`RESEND_AFTER` the *same* request (same id) goes again (iceoryx2 drops a request whose
client has no response connection yet, and a restarting daemon loses what it held; the
daemon answers a repeated id from its reply cache, so nothing runs twice). After
`ANSWER_TIMEOUT` without a reply a call raises `NotAnswering`; with no command service it
raises `NotRunning` at once. After each request and env update the client notifies the
daemon's wake-up event. Sends never block (backpressure: discard), so every call keeps its
deadline.
"""

from __future__ import annotations

import ctypes
import dataclasses
import glob
import os
import re
import socket
import time
from typing import Iterable, Iterator, List, Optional, Sequence

import iceoryx2 as iox2
import numpy as np

from . import _schema as S

ANSWER_TIMEOUT = 3.0
"""How long a call waits for the daemon's reply [s]."""
LOAD_TIMEOUT = 25.0
"""How long a model load waits for its reply [s]: longer than the daemon's longest
`models.load_timeout` (20 s), so the client hears how the load ended."""
RESEND_AFTER = 0.5
"""How long a request waits for its reply before it is sent again, same id [s]."""
ROOT_ENV = "REBLEND_IPC_ROOT"
"""iceoryx2's root directory for reblend's files, when the daemon has one (the systemd unit)."""

_MASK = (1 << 64) - 1


class ReblendError(Exception):
    """Anything that went wrong talking to reblendd."""


class NotRunning(ReblendError):
    """No reblendd serves this instance."""


AWAKE_STEP_MAX = 0.05
"""The longest step an `AwakeClock` counts between two ticks [s], as the Rust client's."""


class AwakeClock:
    """Time spent waiting while awake: the wall time between ticks, each gap counted at
    most `AWAKE_STEP_MAX`. A client that was not running for seconds (the whole machine
    paused by its host) counts 50 ms of it, and looks for the reply before it gives up."""

    def __init__(self) -> None:
        self._last = time.monotonic()
        self.waited = 0.0

    def tick(self) -> float:
        """Counts the time since the last tick (at most `AWAKE_STEP_MAX`); the total."""
        now = time.monotonic()
        self.waited += min(max(now - self._last, 0.0), AWAKE_STEP_MAX)
        self._last = now
        return self.waited


class NotAnswering(ReblendError):
    """The daemon's services exist but no reply came in time."""


class Busy(ReblendError):
    """The daemon is busy with an earlier request of the kind (a model load): try again."""


class Refused(ReblendError):
    """The daemon answered, but not Ok: `code` (a `ReplyCode`), its `reason`, its `status`."""

    def __init__(self, code: S.ReplyCode, reason: str, status: "Status"):
        super().__init__(f"reblendd refused ({code.name}): {reason}")
        self.code = code
        self.reason = reason
        self.status = status


class Rejected(ReblendError):
    """An environment update the daemon rejected, with its `reason`."""

    def __init__(self, reason: str):
        super().__init__(f"the daemon rejected the state: {reason}")
        self.reason = reason


class TypeMismatch(ReblendError):
    """The daemon's payload types differ from this client's (another reblend version)."""


@dataclasses.dataclass(frozen=True)
class Weight:
    """One of the strongest blend weights: database entry `index`, its `weight` now and the
    `target` it glides to."""

    index: int
    weight: float
    target: float


@dataclasses.dataclass(frozen=True)
class LastFault:
    """Why the last fault happened (`code` "none" if there was none)."""

    code: str
    index: Optional[int]
    tick: int
    description: str


@dataclasses.dataclass(frozen=True)
class Status:
    """The daemon's telemetry: the fields of `reblend status --json`."""

    state: str
    tick: int
    phase: float
    model_generation: int
    wake_latency_ns: int
    wake_latency_max_ns: int
    compute_ns: int
    compute_max_ns: int
    missed_periods: int
    env_received: int
    env_applied: int
    env_rejected: int
    env_superseded: int
    env_dropped: int
    last_reject: str
    q: np.ndarray
    weights: List[Weight]
    setpoint: np.ndarray
    #: The robot's last measured joints [rad].
    measured: np.ndarray
    #: The command's velocity [rad/s] and change of velocity [rad/s²] at the last tick.
    velocity: np.ndarray
    acceleration: np.ndarray
    rt_allocations: int
    faults: int
    limited_ticks: int
    realtime_ok: bool
    #: Joints (0-based) whose setpoint lies outside the position limits (held there or
    #: brought inside, never jumped); empty when every joint is inside.
    outside_limits: List[int]
    last_fault: LastFault
    alpha_s: float
    filter: str
    recording: bool

    @staticmethod
    def from_telemetry(t: S.Telemetry) -> "Status":
        """Decodes a telemetry payload (any bytes: codes and lengths are checked)."""
        try:
            state = S.State(t.state).name.lower()
        except ValueError:
            state = "unknown"
        q_dim = min(t.q_dim, S.MAX_Q)
        dofs = min(t.dofs, S.MAX_DOF)
        weights = [
            Weight(int(i), float(w), float(g))
            for i, w, g in zip(t.top_index, t.top_weight, t.top_target)
            if w > 0.0 or g > 0.0
        ]
        f = t.last_fault
        description = S.FAULT_CODES.get(f.code, f"unknown fault code {f.code}")
        code_text = "none" if f.code == S.FaultCode.NONE else description
        index = None if f.index == 0xFFFFFFFF else int(f.index)
        if f.code == S.FaultCode.NONE:
            detail = "none"
        elif index is not None:
            what = "joint" if f.code == S.FaultCode.NON_FINITE_MEASUREMENT else "index"
            detail = f"{description} ({what} {index}, tick {f.tick})"
        else:
            detail = f"{description} (tick {f.tick})"
        return Status(
            state=state,
            tick=t.tick,
            phase=t.phase,
            model_generation=t.model_generation,
            wake_latency_ns=t.wake_latency_ns,
            wake_latency_max_ns=t.wake_latency_max_ns,
            compute_ns=t.compute_ns,
            compute_max_ns=t.compute_max_ns,
            missed_periods=t.missed_periods,
            env_received=t.env_received,
            env_applied=t.env_applied,
            env_rejected=t.env_rejected,
            env_superseded=t.env_superseded,
            env_dropped=t.env_dropped,
            last_reject=S.REJECT_REASONS.get(t.last_reject, "unknown"),
            q=np.array(t.q[:q_dim], dtype=np.float64),
            weights=weights,
            setpoint=np.array(t.setpoint[:dofs], dtype=np.float64),
            measured=np.array(t.measured[:dofs], dtype=np.float64),
            velocity=np.array(t.velocity[:dofs], dtype=np.float64),
            acceleration=np.array(t.acceleration[:dofs], dtype=np.float64),
            rt_allocations=t.rt_allocations,
            faults=t.faults,
            limited_ticks=t.limited_ticks,
            realtime_ok=t.realtime_ok != 0,
            outside_limits=[j for j in range(dofs) if t.outside_limits & (1 << j)],
            last_fault=LastFault(code=code_text, index=index, tick=f.tick, description=detail),
            alpha_s=t.alpha_s,
            filter={0: "none", 1: "first", 2: "second"}.get(t.filter, "unknown"),
            recording=t.recording != 0,
        )


#: What a status request's text starts with to ask for an env publisher's account (the
#: publisher's iceoryx2 id follows, 32 hex digits): `reblend_client::ENV_ACCOUNT_QUERY`.
ENV_ACCOUNT_QUERY = "env-account "


@dataclasses.dataclass(frozen=True)
class EnvAccount:
    """What the daemon did with this client's own env updates, whatever other clients send
    (the telemetry counts every client's together): `reblend_client::EnvAccount`."""

    received: int
    valid: int
    rejected: int
    unknown: int
    dropped: int
    jumps: int
    last_seq: int
    last: str
    last_reject: str
    model_dim: int
    forwarded: int

    @staticmethod
    def parse(line: str) -> "EnvAccount":
        if not line.startswith("env-account "):
            raise ReblendError(f"this reblendd does not report a client's own env updates ({line!r}): update it")
        kv = dict(pair.split("=", 1) for pair in line[len("env-account ") :].split(" "))
        n = lambda k: int(kv.get(k, "0"))  # noqa: E731
        return EnvAccount(
            received=n("received"),
            valid=n("valid"),
            rejected=n("rejected"),
            unknown=n("unknown"),
            dropped=n("dropped"),
            jumps=n("jumps"),
            last_seq=n("last_seq"),
            last=kv.get("last", "none"),
            last_reject=S.REJECT_REASONS.get(n("last_reject"), "unknown"),
            model_dim=n("model_dim"),
            forwarded=n("forwarded"),
        )


@dataclasses.dataclass(frozen=True)
class StreamResult:
    """What the daemon did with a stream of updates."""

    sent: int
    received: int
    applied: int
    rejected: int
    superseded: int
    dropped: int


def _config() -> "iox2.config.Config":
    config = iox2.config.default()
    root = os.environ.get(ROOT_ENV)
    if root:
        if not root.startswith("/"):
            raise ReblendError(f"{ROOT_ENV} = {root!r}: must be an absolute directory path")
        os.makedirs(root, mode=0o700, exist_ok=True)
        g = config.global_cfg
        g.root_path = iox2.Path.new(root if root.endswith("/") else root + "/")
    return config


def _rotl(x: int, r: int) -> int:
    return ((x << r) | (x >> (64 - r))) & _MASK


_ID_BASE = ((os.getpid() << 40) ^ _rotl((time.monotonic_ns() << 8) & _MASK, 17)) & _MASK
_ID_COUNTER = 0


def next_request_id() -> int:
    """A request id unique across clients (never 0), as the Rust client makes them."""
    global _ID_COUNTER
    n = _ID_COUNTER
    _ID_COUNTER += 1
    return (_ID_BASE ^ ((n * 0x9E3779B97F4A7C15) & _MASK)) | 1


_NODE_COUNTER = 0


def _node_name(role: str) -> str:
    global _NODE_COUNTER
    _NODE_COUNTER += 1
    return f"reblend-py-{role}-{os.getpid()}-{_NODE_COUNTER}"


def _check_instance(name: str) -> None:
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name):
        raise ReblendError(f"instance name {name!r} must be 1–64 characters of letters, digits, '_' or '-'")


def _daemon_alive(config: "iox2.config.Config", instance: str) -> Optional[bool]:
    """Whether a live process holds reblendd's command node for `instance`, as the Rust
    client's `ipc::daemon_presence` tells: True, False, or None when it cannot be told (the
    node list unreadable, or a node in it: another user's)."""
    want = f"reblendd-{instance}-cmd"
    try:
        states = iox2.Node.list(iox2.ServiceType.Ipc, config)
    except Exception:
        return None
    alive: Optional[bool] = False
    for state in states:
        if isinstance(state, iox2.NodeState.Alive):
            details = state._0.details
            if details is None:
                alive = None
            elif details.name.as_str() == want:
                return True
        elif isinstance(state, iox2.NodeState.Inaccessible):
            alive = None
        # Dead, or Undefined: a node another process is creating or removing right now.
    return alive


def _service_record(config: "iox2.config.Config", service: str) -> Optional[dict]:
    """iceoryx2's static record of `service` (its types), read from its root directory."""
    try:
        import tomllib
    except ImportError:  # Python < 3.11
        return None
    root = str(config.global_cfg.root_path)
    m = re.search(r'data: "([^"]*)"', root)
    root = m.group(1) if m else root
    for path in glob.glob(os.path.join(root, "services", "*.service")):
        try:
            with open(path, "rb") as f:
                record = tomllib.load(f)
        except (OSError, ValueError):
            continue
        if record.get("service_name") == service:
            return record
    return None


def _type_mismatch(config: "iox2.config.Config", service: str, ours: Sequence[type]) -> TypeMismatch:
    mine = ", ".join(f"{t.type_name()} ({ctypes.sizeof(t)} B, align {ctypes.alignment(t)})" for t in ours)
    theirs = "unknown (its service record could not be read)"
    record = _service_record(config, service)
    if record is not None:
        found = []
        for pattern in record.get("messaging_pattern", {}).values():
            for key, details in pattern.items():
                if key.endswith("type_details") and isinstance(details, dict):
                    p = details.get("payload", details)
                    found.append(f"{p.get('type_name')} ({p.get('size')} B, align {p.get('alignment')})")
        if found:
            theirs = ", ".join(found)
    return TypeMismatch(
        f"{service}: the daemon's payload types are {theirs}; this client's are {mine} "
        f"(schema {S.SCHEMA}): use the Python client of the daemon's reblend version"
    )


def command_service(builder):
    """The command service's builder with every QoS value the daemon sets (`open()` or
    `create()` it)."""
    return (
        builder.request_response(S.Request, S.Reply)
        .max_servers(1)
        .max_clients(S.QOS_COMMAND_MAX_CLIENTS)
        .max_nodes(S.QOS_COMMAND_MAX_NODES)
        .max_active_requests_per_client(S.QOS_COMMAND_MAX_ACTIVE_PER_CLIENT)
        .max_response_buffer_size(S.QOS_COMMAND_RESPONSE_BUFFER)
        .max_loaned_requests(S.QOS_COMMAND_MAX_ACTIVE_PER_CLIENT)
        .enable_safe_overflow_for_requests(False)
        .enable_safe_overflow_for_responses(False)
        .enable_fire_and_forget_requests(False)
    )


def _check(reply: S.Reply) -> str:
    """The reply's message if it is Ok; else `Busy`, `Refused` with the daemon's reason."""
    message = bytes(reply.message.bytes[: min(reply.message.len, S.TEXT)]).decode("utf-8", "replace")
    try:
        rc = S.ReplyCode(reply.code)
    except ValueError:
        raise ReblendError(f"reblendd answered with unknown code {reply.code}: {message}") from None
    if rc == S.ReplyCode.OK:
        return message
    if rc == S.ReplyCode.BUSY:
        raise Busy(f"reblendd is busy: {message} (try again when it has finished)")
    raise Refused(rc, message, Status.from_telemetry(reply.status))


_STOP_WORDS = {
    "ok": S.ReplyCode.OK,
    "bad-request": S.ReplyCode.BAD_REQUEST,
    "refused": S.ReplyCode.REFUSED,
    "failed": S.ReplyCode.FAILED,
    "busy": S.ReplyCode.BUSY,
}


def _stop_by_datagram(instance: str) -> Optional[str]:
    """`stop` over the daemon's stop socket (`<iceoryx2 root>/reblend-<instance>.stop`), as
    the Rust client sends it: a datagram needs no connection, so no other client can keep it
    out by holding connections. The daemon's message if it stopped; `Refused` or `Busy` as
    `_check` raises them; None when there is no socket or no answer came (an older daemon)."""
    root = os.environ.get(ROOT_ENV) or "/tmp/iceoryx2"
    path = os.path.join(root.rstrip("/") or "/", f"reblend-{instance}.stop")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        s.bind(f"\0reblend-py-stop-{os.getpid()}-{time.monotonic_ns():x}")
        s.connect(path)  # only the daemon's socket can answer a connected one
        s.settimeout(ANSWER_TIMEOUT)
        s.send(b"stop")
        answer = s.recv(2 * S.TEXT)
    except OSError:
        return None
    finally:
        s.close()
    word, _, message = answer.decode("utf-8", "replace").partition(" ")
    code = _STOP_WORDS.get(word)
    if code is None:
        return None
    if code == S.ReplyCode.OK:
        return message
    if code == S.ReplyCode.BUSY:
        raise Busy(f"reblendd is busy: {message} (try again when it has finished)")
    raise Refused(code, message, Status.from_telemetry(S.Telemetry()))


class Daemon:
    """A connection to one reblendd instance (its `--instance`)."""

    def __init__(self, instance: str = "default"):
        _check_instance(instance)
        self.instance = instance
        self._config = _config()
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(_node_name("client")))
            .config(self._config)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        prefix = f"reblend/{instance}"
        self._names = {
            "env": f"{prefix}/env",
            "command": f"{prefix}/command",
            "telemetry": f"{prefix}/telemetry",
            "env_ready": f"{prefix}/env-ready",
            "command_ready": f"{prefix}/command-ready",
        }
        service = self._open("command", command_service, (S.Request, S.Reply))
        try:
            self._client = (
                service.client_builder().backpressure_strategy(iox2.BackpressureStrategy.DiscardData).create()
            )
        except Exception as e:  # iceoryx2's ClientCreateError: the service's clients are all taken
            raise ReblendError(
                f"cannot connect to reblendd instance '{instance}': {e!r} "
                "(every connection of its command service is held; `stop` still gets through)"
            ) from e
        self._command_wake = self._notifier("command_ready")
        self._env_wake = None
        self._publisher = None
        self._seq = 0

    # ---- services ------------------------------------------------------------------

    def _open(self, key: str, typed, types: Sequence[type]):
        name = self._names[key]
        try:
            return typed(self._node.service_builder(iox2.ServiceName.new(name))).open()
        except Exception as e:  # the binding raises its own open-error types
            what = e.args[0] if e.args else str(e)
            if "Incompatible" in str(what):
                raise _type_mismatch(self._config, name, types) from None
            raise NotRunning(
                f"no reblendd instance '{self.instance}' is running (start one with `reblendd --instance {self.instance}`)"
            ) from None

    def _notifier(self, key: str):
        """The wake-up event's notifier, or None (the daemon then finds the work at its poll)."""
        try:
            service = (
                self._node.service_builder(iox2.ServiceName.new(self._names[key]))
                .event()
                .max_notifiers(S.QOS_WAKE_MAX_NOTIFIERS)
                .max_listeners(S.QOS_WAKE_MAX_LISTENERS)
                .max_nodes(S.QOS_WAKE_MAX_NODES)
                .open()
            )
            return service.notifier_builder().create()
        except Exception:
            return None

    # ---- requests ------------------------------------------------------------------

    def request_raw(self, req: S.Request, timeout: float = ANSWER_TIMEOUT) -> S.Reply:
        """Sends `req` as it is (its id included) and waits for the reply, resending the same
        request after `RESEND_AFTER`, for at most `timeout` seconds of time this client was
        awake (`AwakeClock`: a host that pauses the machine does not count). Any reply code."""
        clock = AwakeClock()
        # Every copy sent stays listened to (the daemon may answer the first while the
        # resend waits in its queue), up to the port's limit of outstanding requests.
        copies = []
        while clock.waited < timeout:
            if len(copies) == S.QOS_COMMAND_MAX_ACTIVE_PER_CLIENT - 1:
                copies.pop(0)
            copies.append(self._client.send_copy(req))
            if self._command_wake is not None:
                self._command_wake.notify()
            resend = min(clock.waited + RESEND_AFTER, timeout)
            while True:
                for pending in copies:
                    response = pending.receive()
                    if response is None:
                        continue
                    reply = S.Reply.from_buffer_copy(response.payload().contents)
                    if reply.schema != S.SCHEMA:
                        raise TypeMismatch(f"the daemon speaks schema {reply.schema}; this client {S.SCHEMA}")
                    if reply.id == req.id:
                        return reply
                    # else: a late reply to an earlier request, not this one's answer
                if clock.tick() >= resend:
                    break
                time.sleep(0.001)
        alive = _daemon_alive(self._config, self.instance)
        if alive is True:
            why = "though its process still runs (is it overloaded or hung? see its log)"
        elif alive is False:
            why = "and no reblendd process holds the instance any more (it exited or was killed: see its log)"
        else:
            why = "and whether its process runs cannot be told (is it overloaded or hung? see its log)"
        raise NotAnswering(
            f"reblendd instance '{self.instance}' is not answering: no reply within {timeout:g} s, {why}"
        )

    def _request(
        self, code: S.CommandCode, value: float = 0.0, text: str = "", metric=None, timeout: float = ANSWER_TIMEOUT
    ) -> S.Reply:
        req = S.Request()
        req.schema = S.SCHEMA
        req.code = int(code)
        req.id = next_request_id()
        req.value = float(value)
        raw = text.encode("utf-8")
        if len(raw) > S.TEXT:
            raise ReblendError(f"a path must have at most {S.TEXT} bytes, {text!r} has {len(raw)}")
        req.text.len = len(raw)
        ctypes.memmove(req.text.bytes, raw, len(raw))
        if metric is not None:
            z = np.asarray(metric, dtype=np.float64)
            n = z.shape[0]
            if z.shape != (n, n) or not 1 <= n <= S.MAX_Q:
                raise ReblendError(f"the metric's Z must be n × n with 1 ≤ n ≤ {S.MAX_Q}, got {z.shape}")
            req.metric_dim = n
            for k, v in enumerate(z.reshape(-1)):
                req.metric[k] = float(v)
        return self.request_raw(req, timeout)

    def _call(self, code: S.CommandCode, **kw) -> str:
        return _check(self._request(code, **kw))

    def status(self) -> Status:
        """The daemon's telemetry now."""
        reply = self._request(S.CommandCode.STATUS)
        _check(reply)
        return Status.from_telemetry(reply.status)

    def load(self, path: str) -> str:
        """Makes the daemon load the model file at `path` (a path the daemon can read)."""
        return self._call(S.CommandCode.LOAD_MODEL, text=os.path.abspath(path), timeout=LOAD_TIMEOUT)

    def set_alpha_s(self, alpha_s: float) -> str:
        """Sets α_s of eq. 12 [1/s]."""
        return self._call(S.CommandCode.SET_ALPHA_S, value=alpha_s)

    def set_metric(self, z) -> str:
        """Replaces the metric by M = ZᵀZ (`z`: n × n)."""
        return self._call(S.CommandCode.SET_METRIC, metric=z)

    def start(self) -> str:
        """Starts the movement from the robot's measured pose."""
        return self._call(S.CommandCode.START)

    def stop(self) -> str:
        """Decelerates to a hold. Over the daemon's stop socket first, which no other client
        can exhaust (see RELIABILITY.md), then as a request."""
        answer = _stop_by_datagram(self.instance)
        if answer is not None:
            return answer
        return self._call(S.CommandCode.STOP)

    def reset(self) -> str:
        """Leaves Fault or Done: back to Ready, holding the pose (the commanded one while the robot executes commands, else the measured one)."""
        return self._call(S.CommandCode.RESET)

    def home(self) -> str:
        """Moves the arm to the blend's start pose at the current state, within the limits;
        the daemon is Ready when it arrives."""
        return self._call(S.CommandCode.HOME)

    def write_stats(self, reset: bool = False) -> str:
        """Makes the daemon write its .hgrm files (`reset`: then start a new window)."""
        return self._call(S.CommandCode.WRITE_STATS, value=1.0 if reset else 0.0)

    def record_start(self, path: str) -> str:
        """Starts recording the run to `path`, a new MCAP file the daemon creates."""
        return self._call(S.CommandCode.RECORD_START, text=os.path.abspath(path))

    def record_stop(self) -> str:
        """Ends the recording; the reply counts the messages of every channel."""
        return self._call(S.CommandCode.RECORD_STOP)

    def shutdown(self) -> str:
        """Stops the motion, holds, writes statistics and ends the daemon."""
        return self._call(S.CommandCode.SHUTDOWN)

    # ---- environment states --------------------------------------------------------

    def _env(self):
        if self._publisher is None:
            service = self._open(
                "env",
                lambda b: b.publish_subscribe(S.EnvUpdate)
                .max_publishers(S.QOS_ENV_MAX_PUBLISHERS)
                .max_subscribers(S.QOS_ENV_MAX_SUBSCRIBERS)
                .max_nodes(S.QOS_ENV_MAX_NODES)
                .subscriber_max_buffer_size(S.QOS_ENV_BUFFER)
                .subscriber_max_borrowed_samples(1)
                .history_size(0)
                .enable_safe_overflow(True),
                (S.EnvUpdate,),
            )
            self._publisher = service.publisher_builder().create()
            self._env_wake = self._notifier("env_ready")
        return self._publisher

    def publish(self, q: Sequence[float]) -> None:
        """Publishes one environment state, numbered and stamped, without waiting."""
        q = [float(v) for v in q]
        if not 1 <= len(q) <= S.MAX_Q:
            raise ReblendError(f"a state has 1 to {S.MAX_Q} components, got {len(q)}")
        u = S.EnvUpdate()
        u.schema = S.SCHEMA
        u.dim = len(q)
        u.seq = self._seq
        u.stamp_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        for i, v in enumerate(q):
            u.q[i] = v
        self._env().send_copy(u)
        if self._env_wake is not None:
            self._env_wake.notify()
        self._seq += 1

    def _await_accounted(self, before: Status, sent: int) -> Status:
        deadline = time.monotonic() + ANSWER_TIMEOUT
        while True:
            s = self.status()
            seen = (s.env_received - before.env_received) + (s.env_dropped - before.env_dropped)
            if seen >= sent:
                return s
            if time.monotonic() > deadline:
                raise NotAnswering(f"the daemon accounted for {seen} of {sent} updates within {ANSWER_TIMEOUT:g} s")
            time.sleep(0.005)

    def env_account(self) -> EnvAccount:
        """What the daemon did with this client's own env updates so far (`EnvAccount`)."""
        publisher_id = self._env().id.value
        reply = self._request(S.CommandCode.STATUS, text=f"{ENV_ACCOUNT_QUERY}{publisher_id:032x}")
        return EnvAccount.parse(_check(reply))

    def state(self, q: Sequence[float]) -> None:
        """Sends one environment state and waits until the daemon took it; raises `Rejected`
        with the daemon's reason if it refused it. Judged by this client's own account, not
        the telemetry's counters (another client's rejection was reported as this one's,
        and one streaming alongside hid this one's)."""
        before = self.env_account()
        self.publish(q)
        deadline = time.monotonic() + ANSWER_TIMEOUT
        while True:
            after = self.env_account()
            if after.received + after.dropped > before.received + before.dropped:
                break
            if time.monotonic() > deadline:
                raise NotAnswering(f"the daemon did not read the update within {ANSWER_TIMEOUT:g} s")
            time.sleep(0.002)
        # Until the control loop has taken it (applied or rejected it).
        while self.status().env_received < after.forwarded and time.monotonic() < deadline:
            time.sleep(0.002)
        if after.dropped > before.dropped:
            raise ReblendError("the update was dropped before the daemon read it (it was starved of CPU)")
        if after.rejected > before.rejected:
            raise Rejected(after.last_reject)
        if after.unknown > before.unknown:
            raise ReblendError("the update arrived while the daemon swapped its model: whether it was applied cannot be told")

    def stream(self, states: Iterable[Sequence[float]], rate_hz: float) -> StreamResult:
        """Publishes `states` at `rate_hz` (absolute schedule) and returns what the daemon
        did with them, once it has accounted for every one."""
        if not (0.0 < rate_hz <= 100_000.0):
            raise ReblendError(f"rate_hz must be in (0, 100000], got {rate_hz}")
        before = self.status()
        t0 = time.monotonic()
        sent = 0
        for q in states:
            due = t0 + sent / rate_hz
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self.publish(q)
            sent += 1
        after = self._await_accounted(before, sent)
        return StreamResult(
            sent=sent,
            received=after.env_received - before.env_received,
            applied=after.env_applied - before.env_applied,
            rejected=after.env_rejected - before.env_rejected,
            superseded=after.env_superseded - before.env_superseded,
            dropped=after.env_dropped - before.env_dropped,
        )

    # ---- telemetry -----------------------------------------------------------------

    def telemetry(self, timeout: float = ANSWER_TIMEOUT) -> Iterator[Status]:
        """Telemetry samples as the daemon publishes them (`telemetry.rate_hz`), forever;
        raises `NotAnswering` after `timeout` seconds without one."""
        service = self._open(
            "telemetry",
            lambda b: b.publish_subscribe(S.Telemetry)
            .max_publishers(S.QOS_TELEMETRY_MAX_PUBLISHERS)
            .max_subscribers(S.QOS_TELEMETRY_MAX_SUBSCRIBERS)
            .max_nodes(S.QOS_TELEMETRY_MAX_NODES)
            .subscriber_max_buffer_size(S.QOS_TELEMETRY_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .history_size(1)
            .enable_safe_overflow(True),
            (S.Telemetry,),
        )
        subscriber = service.subscriber_builder().buffer_size(S.QOS_TELEMETRY_BUFFER).create()
        last = time.monotonic()
        while True:
            sample = subscriber.receive()
            if sample is None:
                if time.monotonic() - last > timeout:
                    raise NotAnswering(f"no telemetry from instance '{self.instance}' for {timeout:g} s")
                time.sleep(0.002)
                continue
            last = time.monotonic()
            yield Status.from_telemetry(S.Telemetry.from_buffer_copy(sample.payload().contents))
