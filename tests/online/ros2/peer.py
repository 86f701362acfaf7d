"""A foreign ROS 2 peer for reblend-ros2's tests: Eclipse Cyclone DDS (the DDS of
rmw_cyclonedds_cpp) through its Python binding, with the ROS 2 message types defined by
their DDS names, as a ROS 2 node on another host would see them. No ROS install.

Driven over stdin, one JSON command a line; each answer is one JSON line on stdout:
  {"cmd": "wait_joints", "timeout": S}      until a joint state arrives
  {"cmd": "count", "seconds": S}            joint states received in the next S seconds
  {"cmd": "env", "states": [[..], ..], "hz": R}   publishes each on ~/env at R per second
  {"cmd": "rejections", "min": N, "timeout": S}   ~/env_rejected texts seen (waits for N)
  {"cmd": "env_state", "timeout": S}        the last ~/env_state seen
  {"cmd": "point", "xyz": [x, y, z], "frame": F}   publishes a PointStamped on ~/env_point
  {"cmd": "status", "timeout": S}           the last /diagnostics and ~/weights seen
  {"cmd": "stop", "timeout": S}             calls ~/stop (std_srvs/Trigger, Cyclone's mapping)
  {"cmd": "param_model", "path": P, "timeout": S}   sets the parameter `model` (rcl_interfaces
                                            SetParameters; the request plain, as in the enhanced mapping)
  {"cmd": "quit"}
"""

import json
import os
import random
import sys
import threading
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, int64, sequence, uint8, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: uint32
    stride: uint32


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout
    data: sequence[float64]


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class PointStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PointStamped_"):
    header: Header
    point: Point


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


# rmw_cyclonedds's service mapping: the request header (client GUID, sequence) first.
@dataclass
class TriggerRequest(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Request_"):
    client_guid: uint64
    sequence: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class TriggerResponse(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Response_"):
    client_guid: uint64
    sequence: int64
    success: bool
    message: str


@dataclass
class ParameterValue(IdlStruct, typename="rcl_interfaces::msg::dds_::ParameterValue_"):
    type: uint8
    bool_value: bool
    integer_value: int64
    double_value: float64
    string_value: str
    byte_array_value: sequence[uint8]
    bool_array_value: sequence[bool]
    integer_array_value: sequence[int64]
    double_array_value: sequence[float64]
    string_array_value: sequence[str]


@dataclass
class Parameter(IdlStruct, typename="rcl_interfaces::msg::dds_::Parameter_"):
    name: str
    value: ParameterValue


@dataclass
class SetParametersRequest(IdlStruct, typename="rcl_interfaces::srv::dds_::SetParameters_Request_"):
    parameters: sequence[Parameter]


@dataclass
class SetParametersResult(IdlStruct, typename="rcl_interfaces::msg::dds_::SetParametersResult_"):
    successful: bool
    reason: str


@dataclass
class SetParametersResponse(IdlStruct, typename="rcl_interfaces::srv::dds_::SetParameters_Response_"):
    results: sequence[SetParametersResult]


PARAMETER_STRING = 4

RELIABLE = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile, Policy.History.KeepLast(10))
# Best effort, as the sensor-data writer; a deep reader queue, so a peer thread that the
# test machine's load holds off for a while loses nothing it was sent.
SENSOR = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1000))


class Peer:
    def __init__(self, domain, node):
        self.dp = DomainParticipant(domain)
        self.lock = threading.Lock()
        self.joint_times = []
        self.last_joint = None
        self.rejections = []
        self.env_state = None
        self.replies = []
        self.readers = []
        self.listen(f"rt/joint_states", JointState, SENSOR, self.on_joint)
        self.listen(f"rt/{node}/env_rejected", String, RELIABLE, lambda s: self.rejections.append(s.data))
        self.listen(f"rt/{node}/env_state", Float64MultiArray, RELIABLE, self.on_env_state)
        self.listen(f"rr/{node}/stopReply", TriggerResponse, RELIABLE, self.replies.append)
        self.param_replies = []
        self.listen(f"rr/{node}/set_parametersReply", SetParametersResponse, RELIABLE, self.param_replies.append)
        self.param_rq = DataWriter(
            self.dp, Topic(self.dp, f"rq/{node}/set_parametersRequest", SetParametersRequest), qos=RELIABLE
        )
        self.diagnostics = None
        self.weights = None
        self.listen("rt/diagnostics", DiagnosticArray, RELIABLE, lambda s: setattr(self, "diagnostics", s))
        self.listen(f"rt/{node}/weights", Float64MultiArray, RELIABLE, lambda s: setattr(self, "weights", s))
        self.point = DataWriter(self.dp, Topic(self.dp, f"rt/{node}/env_point", PointStamped), qos=RELIABLE)
        self.env = DataWriter(self.dp, Topic(self.dp, f"rt/{node}/env", Float64MultiArray), qos=RELIABLE)
        self.stop_rq = DataWriter(self.dp, Topic(self.dp, f"rq/{node}/stopRequest", TriggerRequest), qos=RELIABLE)
        self.guid = int.from_bytes(os.urandom(8), "little")
        self.seq = 0

    def listen(self, name, ty, qos, on_sample):
        reader = DataReader(self.dp, Topic(self.dp, name, ty), qos=qos)
        self.readers.append(reader)

        def loop():
            while True:
                for s in reader.take_iter(timeout=duration(milliseconds=200)):
                    with self.lock:
                        on_sample(s)

        threading.Thread(target=loop, daemon=True).start()

    def on_joint(self, s):
        self.joint_times.append(time.monotonic())
        self.last_joint = s

    def on_env_state(self, s):
        self.env_state = list(s.data)

    def wait(self, timeout, done):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if done():
                    return True
            time.sleep(0.01)
        return False

    def handle(self, c):
        cmd = c["cmd"]
        if cmd == "wait_joints":
            t0 = time.monotonic()
            n0 = len(self.joint_times)
            ok = self.wait(c["timeout"], lambda: len(self.joint_times) > n0)
            return {"ok": ok, "after_s": time.monotonic() - t0}
        if cmd == "count":
            t0 = time.monotonic()
            time.sleep(c["seconds"])
            t1 = time.monotonic()
            with self.lock:
                n = sum(1 for t in self.joint_times if t0 <= t < t1)
                j = self.last_joint
            names = list(j.name) if j else []
            positions = list(j.position) if j else []
            return {"received": n, "seconds": t1 - t0, "names": names, "positions": positions}
        if cmd == "env":
            # jitter_ms: each gap lengthened by a uniform draw, so the sends fall at every
            # phase of the daemon's tick (a period of whole ticks would sit at one phase).
            period, jitter = 1.0 / c["hz"], c.get("jitter_ms", 0.0) / 1e3
            rng = random.Random(c.get("seed", 1))
            next_t = time.monotonic()
            for q in c["states"]:
                dim = MultiArrayDimension(label="q", size=len(q), stride=len(q))
                self.env.write(Float64MultiArray(layout=MultiArrayLayout(dim=[dim], data_offset=0), data=q))
                next_t += period + rng.uniform(0.0, jitter)
                time.sleep(max(0.0, next_t - time.monotonic()))
            return {"sent": len(c["states"])}
        if cmd == "rejections":
            self.wait(c["timeout"], lambda: len(self.rejections) >= c["min"])
            with self.lock:
                return {"rejections": list(self.rejections)}
        if cmd == "env_state":
            self.wait(c["timeout"], lambda: self.env_state is not None)
            with self.lock:
                return {"env_state": self.env_state}
        if cmd == "stop":
            self.seq += 1
            n0 = len(self.replies)
            self.stop_rq.write(TriggerRequest(client_guid=self.guid, sequence=self.seq, structure_needs_at_least_one_member=0))
            self.wait(c["timeout"], lambda: len(self.replies) > n0)
            with self.lock:
                mine = [r for r in self.replies if r.client_guid == self.guid and r.sequence == self.seq]
            if not mine:
                return {"answered": False}
            return {"answered": True, "success": mine[0].success, "message": mine[0].message}
        if cmd == "point":
            x, y, z = c["xyz"]
            now = time.time()
            stamp = Time(sec=int(now), nanosec=int((now % 1) * 1e9))
            self.point.write(PointStamped(header=Header(stamp=stamp, frame_id=c["frame"]), point=Point(x=x, y=y, z=z)))
            return {"sent": 1}
        if cmd == "status":
            self.wait(c["timeout"], lambda: self.diagnostics is not None and self.weights is not None)
            with self.lock:
                d, w = self.diagnostics, self.weights
            out = {}
            if d is not None and d.status:
                st = d.status[0]
                out["diagnostics"] = {"level": st.level, "name": st.name, "message": st.message,
                                      "values": {kv.key: kv.value for kv in st.values}}
            if w is not None:
                out["weights"] = {"dims": [[x.label, x.size, x.stride] for x in w.layout.dim], "data": list(w.data)}
            return out
        if cmd == "param_model":
            v = ParameterValue(PARAMETER_STRING, False, 0, 0.0, c["path"], [], [], [], [], [])
            n0 = len(self.param_replies)
            self.param_rq.write(SetParametersRequest(parameters=[Parameter(name="model", value=v)]))
            self.wait(c["timeout"], lambda: len(self.param_replies) > n0)
            with self.lock:
                if len(self.param_replies) == n0:
                    return {"answered": False}
                r = self.param_replies[-1].results
            return {"answered": True, "results": [{"successful": x.successful, "reason": x.reason} for x in r]}
        raise ValueError(f"unknown command {cmd}")


def main():
    domain = int(sys.argv[1])
    node = sys.argv[2]
    peer = Peer(domain, node)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        c = json.loads(line)
        if c["cmd"] == "quit":
            break
        print(json.dumps(peer.handle(c)), flush=True)


if __name__ == "__main__":
    main()
