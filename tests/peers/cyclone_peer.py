#!/usr/bin/env python3
"""A ROS 2 peer on Eclipse Cyclone DDS (what rmw_cyclonedds_cpp uses), for interop tests.

Message types are built at run time from definitions rosbags knows (its ROS 2 Humble
typestore, plus our own .msg files for tdp_msgs), named as a ROS 2 RMW names them
(`std_msgs::msg::dds_::String_` on topic `rt/chatter`), speaking XCDR1 like rmw does.

    cyclone_peer.py sub --topic T --type pkg/msg/T [--qos reliable|best_effort] --count N [--timeout S]
    cyclone_peer.py sub-bag BAG [--timeout S]       every topic of BAG, until its counts arrived
    cyclone_peer.py pub --topic T --type pkg/msg/T --values JSON_LIST [--qos ...] [--rate HZ]
    cyclone_peer.py writers --seconds S                every DDS writer on the domain
    cyclone_peer.py action-server --action NAME --type pkg/action/T --result JSON [--seconds S]

`sub`/`sub-bag` print "READY" on stderr once their readers exist, then one JSON line per
message: {"topic": ..., "value": {...}} (value conventions as tests/peers/bag_dump.py).
`pub` waits until a subscriber has matched, then publishes each value of the list.
`writers` prints one JSON line {"topic": DDS topic name, "type": DDS type name} per writer
it discovers (DCPSPublication, as Cyclone sees the graph) until S seconds or SIGINT/SIGTERM.
`action-server` serves an action as rmw_cyclonedds_cpp does: on its send_goal and get_result
services every request carries rmw_cyclonedds' request header (client GUID, sequence number:
16 bytes before the request), echoed in the reply. Each goal is accepted and succeeds with
--result; one JSON line {"service": ..., "request": {...}} per request it decodes.
"""
import argparse
import dataclasses
import json
import math
import os
import pathlib
import struct
import sys
import time
import types as pytypes

# Large best-effort messages (a 1280x720 image is 2.7 MB of fragments) need a receive
# buffer above Linux's 208 KiB default, as the ROS 2 docs advise for rmw_cyclonedds.
os.environ.setdefault(
    "CYCLONEDDS_URI",
    '<CycloneDDS><Domain><Internal><SocketReceiveBufferSize min="default" max="4MB"/></Internal></Domain></CycloneDDS>',
)

import cyclonedds.idl.types as t  # noqa: E402 (after the environment is set)
from cyclonedds.core import Policy, Qos, WaitSet, ReadCondition, ViewState, InstanceState, SampleState
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype

ROOT = pathlib.Path(__file__).resolve().parents[2]

PRIMITIVES = {
    "bool": bool, "byte": t.uint8, "char": t.uint8, "int8": t.int8, "uint8": t.uint8,
    "int16": t.int16, "uint16": t.uint16, "int32": t.int32, "uint32": t.uint32,
    "int64": t.int64, "uint64": t.uint64, "float32": t.float32, "float64": t.float64, "string": str,
}


def typestore(extra_bag=None):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    custom = {}
    for path in sorted((ROOT / "msgs" / "msg").glob("*.msg")):
        custom.update(get_types_from_msg(path.read_text(), f"tdp_msgs/msg/{path.stem}"))
    ts.register(custom)
    if extra_bag is not None:
        from rosbags.highlevel import AnyReader
        with AnyReader([extra_bag], default_typestore=ts) as reader:
            ts.register({k: v for k, v in reader.typestore.fielddefs.items() if k not in ts.fielddefs})
    return ts


class Types:
    """Cyclone IdlStruct classes for ROS types, built from a rosbags typestore."""

    def __init__(self, ts):
        self.ts = ts
        self.classes = {}

    def annotation(self, desc):
        kind, rest = desc
        if kind == Nodetype.BASE:
            return PRIMITIVES[rest[0]]
        if kind == Nodetype.NAME:
            return self.get(rest)
        elem, count = rest
        inner = self.annotation(elem)
        if kind == Nodetype.ARRAY:
            return t.array[inner, count]
        return t.sequence[inner, count] if count else t.sequence[inner]

    def get(self, ros_name):
        if ros_name in self.classes:
            return self.classes[ros_name]
        pkg, kind, name = ros_name.split("/")
        fields = self.ts.fielddefs[ros_name][1]
        annotations = {n: self.annotation(d) for n, d in fields}
        if not annotations:
            annotations = {"structure_needs_at_least_one_member": t.uint8}
        cls = pytypes.new_class(
            f"{pkg}_{name}", (IdlStruct,), {"typename": f"{pkg}::{kind}::dds_::{name}_"},
            lambda ns: ns.update({"__annotations__": annotations}),
        )
        cls = dataclasses.dataclass(cls)
        self.classes[ros_name] = cls
        return cls

    def build(self, ros_name, value):
        """An instance of the class for ros_name from a JSON-like value."""
        cls = self.get(ros_name)
        fields = dict(self.ts.fielddefs[ros_name][1])
        kwargs = {}
        for f in dataclasses.fields(cls):
            v = value.get(f.name) if isinstance(value, dict) else None
            kwargs[f.name] = self.build_field(fields.get(f.name), v)
        return cls(**kwargs)

    def build_field(self, desc, v):
        if desc is None:
            return 0
        kind, rest = desc
        if kind == Nodetype.BASE:
            name = rest[0]
            if name == "string":
                return v or ""
            if name == "bool":
                return bool(v)
            if name.startswith("float"):
                return float(v or 0.0)
            return int(v or 0)
        if kind == Nodetype.NAME:
            return self.build(rest, v or {})
        elem, count = rest
        items = list(v or [])
        if kind == Nodetype.ARRAY and not items:
            items = [None] * count
        return [self.build_field(elem, x) for x in items]


def plain(v):
    if isinstance(v, bool):
        return v
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    if isinstance(v, str):
        return v
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if dataclasses.is_dataclass(v):
        return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    raise TypeError(type(v))


def qos(reliability, depth=100):
    rel = Policy.Reliability.Reliable(duration(seconds=1)) if reliability == "reliable" else Policy.Reliability.BestEffort
    return Qos(rel, Policy.Durability.Volatile, Policy.History.KeepLast(depth), Policy.DataRepresentation(use_cdrv0_representation=True))


def dds_topic(name):
    return "rt" + name if name.startswith("/") else "rt/" + name


def receive(dp, readers, expected, timeout):
    """readers: {topic: reader}; expected: {topic: count}. Prints JSON lines as they come."""
    got = {topic: 0 for topic in readers}
    end = time.time() + timeout
    while time.time() < end and any(got[k] < expected[k] for k in readers):
        progressed = False
        for topic, reader in readers.items():
            for sample in reader.take(N=100):
                if type(sample).__name__ == "InvalidSample":
                    continue  # a state change (e.g. "no writers left"), not data
                got[topic] += 1
                progressed = True
                sys.stdout.write(json.dumps({"topic": topic, "value": plain(sample)}, ensure_ascii=False) + "\n")
        sys.stdout.flush()
        if not progressed:
            time.sleep(0.005)
    missing = {k: expected[k] - got[k] for k in readers if got[k] < expected[k]}
    if missing:
        print(f"timed out; still missing {missing}", file=sys.stderr)
        return 1
    return 0


def image_payload(stamp_ns, frame_id, data):
    """A sensor_msgs/Image CDR payload (1280x720 rgb8), built with struct rather than
    Python's per-element serializer, as a C++ node's generated code would."""
    fid = frame_id.encode() + b"\0"
    body = struct.pack("<iII", stamp_ns // 10**9, stamp_ns % 10**9, len(fid)) + fid
    body += b"\0" * (-len(body) % 4)
    body += struct.pack("<III", 720, 1280, 5) + b"rgb8\0" + b"\0"  # ... encoding, is_bigendian
    body += b"\0" * (-len(body) % 4)
    body += struct.pack("<II", 3840, len(data)) + data
    return b"\0\1\0\0" + body


def bench(a, dp):
    """One side of `tdp bench dds`: Cyclone's C core moves the bytes; Python only stamps
    and parses the header fields, so the binding's per-byte serializer is out of the way."""
    ts = typestore()
    base = Types(ts).get("sensor_msgs/msg/Image")

    class FastImage(base):
        payload = b""

        def serialize(self, *args, **kwargs):
            return self.payload

        @classmethod
        def deserialize(cls, data, *args, **kwargs):
            sec, nsec, flen = struct.unpack_from("<iII", data, 4)
            return pytypes.SimpleNamespace(stamp=sec * 10**9 + nsec, frame=bytes(data[16:16 + flen - 1]).decode())

    topic = Topic(dp, "rt/bench/image", base)
    count = round(a.rate * a.seconds)
    cpu0 = time.process_time()
    if a.cmd == "bench-pub":
        writer = DataWriter(dp, topic, qos=qos(a.qos, 10))
        end = time.time() + 30
        while writer.get_publication_matched_status().current_count < a.subscribers and time.time() < end:
            time.sleep(0.01)
        time.sleep(1.0)
        data = bytes(i % 251 for i in range(1280 * 720 * 3))
        sample = base.__new__(FastImage)
        period, start, sent = 1.0 / a.rate, time.time(), 0
        cpu0 = time.process_time()
        for seq in range(count):
            delay = start + seq * period - time.time()
            if delay > 0:
                time.sleep(delay)
            sample.payload = image_payload(time.time_ns(), str(seq), data)
            writer.write(sample)
            sent += 1
        cpu = 100 * (time.process_time() - cpu0) / (time.time() - start)
        time.sleep(2.0)
        print(json.dumps({"sent": sent, "cpu_pct": cpu}), flush=True)
        return 0
    topic_fast = topic
    topic_fast.data_type = FastImage
    reader = DataReader(dp, topic_fast, qos=qos(a.qos, 30))
    print("READY", file=sys.stderr, flush=True)
    latencies, seen, first, last = [], set(), None, time.time()
    end = time.time() + a.seconds + 40
    while len(seen) < count and time.time() < end and not (first and time.time() - last > 5):
        samples = reader.take(N=10)
        if not samples:
            time.sleep(0.0005)
            continue
        for s in samples:
            if type(s).__name__ == "InvalidSample":
                continue
            now = time.time_ns()
            if first is None:
                first, cpu0 = time.time(), time.process_time()
            last = time.time()
            latencies.append((now - s.stamp) / 1e6)
            seen.add(s.frame)
    latencies.sort()
    pct = lambda p: latencies[round((len(latencies) - 1) * p)] if latencies else float("nan")
    cpu = 100 * (time.process_time() - cpu0) / max(time.time() - (first or time.time()), 1e-3)
    print(json.dumps({"received": len(seen), "p50_ms": pct(0.5), "p99_ms": pct(0.99), "cpu_pct": cpu}), flush=True)
    return 0


def action_types(ts, action):
    """Registers pkg/action/T's goal, result and the service types ROS 2 makes of them
    (from msgs/interfaces, as rosidl does) in ts."""
    pkg, _, name = action.split("/")
    text = (ROOT / "msgs" / "interfaces" / pkg / "action" / f"{name}.action").read_text()
    goal, result, feedback = (part.strip() + "\n" for part in text.split("\n---"))
    for path in sorted((ROOT / "msgs" / "interfaces" / pkg / "msg").glob("*.msg")):
        ts.register(get_types_from_msg(path.read_text(), f"{pkg}/msg/{path.stem}"))
    defs = {
        f"{pkg}/action/{name}_Goal": goal,
        f"{pkg}/action/{name}_Result": result,
        f"{pkg}/action/{name}_Feedback": feedback,
    }
    for type_name, body in defs.items():
        ts.register(get_types_from_msg(body, type_name))
    services = {
        "SendGoal_Request": f"unique_identifier_msgs/msg/UUID goal_id\n{pkg}/action/{name}_Goal goal\n",
        "SendGoal_Response": "bool accepted\nbuiltin_interfaces/msg/Time stamp\n",
        "GetResult_Request": "unique_identifier_msgs/msg/UUID goal_id\n",
        "GetResult_Response": f"int8 status\n{pkg}/action/{name}_Result result\n",
    }
    for suffix, body in services.items():
        ts.register(get_types_from_msg(body, f"{pkg}/action/{name}_{suffix}"))


def with_cyclone_header(types, ros_name):
    """The class of ros_name as rmw_cyclonedds_cpp puts it on a service topic: its request
    header (cdds_request_header_t: uint64 guid, int64 seq) first, same DDS type name."""
    base = types.get(ros_name)
    annotations = {"header_guid": t.uint64, "header_seq": t.int64}
    annotations.update({f.name: f.type for f in dataclasses.fields(base)})
    cls = pytypes.new_class(
        base.__name__ + "_cyclone", (IdlStruct,), {"typename": base.__idl_typename__},
        lambda ns: ns.update({"__annotations__": annotations}),
    )
    return dataclasses.dataclass(cls)


def action_server(dp, action_name, action_type, result_json, seconds):
    import signal
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    ts = typestore()
    action_types(ts, action_type)
    types = Types(ts)
    base = action_name.rstrip("/") + "/_action/"
    services = {}
    for service, request, response in (
        ("send_goal", "SendGoal_Request", "SendGoal_Response"),
        ("get_result", "GetResult_Request", "GetResult_Response"),
    ):
        req = with_cyclone_header(types, f"{action_type}_{request}")
        rep = with_cyclone_header(types, f"{action_type}_{response}")
        reader = DataReader(dp, Topic(dp, f"rq{base}{service}Request", req), qos=qos("reliable"))
        writer = DataWriter(dp, Topic(dp, f"rr{base}{service}Reply", rep), qos=qos("reliable"))
        services[service] = (reader, writer, rep)
    result = json.loads(result_json)
    print("READY", file=sys.stderr, flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop:
        for service, (reader, writer, rep) in services.items():
            try:
                requests = reader.take(N=16)
            except Exception as e:  # bytes that are not this mapping's layout
                print(f"UNDECODABLE {service}: {e}", file=sys.stderr, flush=True)
                continue
            for r in requests:
                body = {f.name: plain(getattr(r, f.name)) for f in dataclasses.fields(r)
                        if not f.name.startswith("header_")}
                print(json.dumps({"service": service, "request": body}), flush=True)
                header = {"header_guid": r.header_guid, "header_seq": r.header_seq}
                if service == "send_goal":
                    stamp = types.build("builtin_interfaces/msg/Time", {})
                    writer.write(rep(**header, accepted=True, stamp=stamp))
                else:
                    res = types.build(f"{action_type}_Result", result)
                    writer.write(rep(**header, status=4, result=res))  # STATUS_SUCCEEDED
        time.sleep(0.01)
    return 0


def writers(dp, seconds):
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    import signal
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    reader = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    seen = set()
    print("READY", file=sys.stderr, flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop:
        for w in reader.take(N=256):
            key = (w.topic_name, w.type_name)
            if w.topic_name is not None and key not in seen:  # None: a writer gone
                seen.add(key)
                print(json.dumps({"topic": w.topic_name, "type": w.type_name}), flush=True)
        time.sleep(0.05)
    return 0


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sub")
    s.add_argument("--topic", required=True)
    s.add_argument("--type", required=True)
    s.add_argument("--qos", default="reliable")
    s.add_argument("--count", type=int, required=True)
    s.add_argument("--timeout", type=float, default=30)
    b = sub.add_parser("sub-bag")
    b.add_argument("bag", type=pathlib.Path)
    b.add_argument("--timeout", type=float, default=60)
    w = sub.add_parser("pub")
    w.add_argument("--topic", required=True)
    w.add_argument("--type", required=True)
    w.add_argument("--values", help="JSON list of messages")
    w.add_argument("--values-file", type=pathlib.Path, help="file holding the JSON list")
    w.add_argument("--qos", default="reliable")
    w.add_argument("--rate", type=float, default=50)
    w.add_argument("--timeout", type=float, default=30)
    w.add_argument("--as-type", help="announce this DDS type name instead (to send a peer bytes it cannot decode)")
    srv = sub.add_parser("action-server")
    srv.add_argument("--action", required=True, help="e.g. /franka_gripper/grasp")
    srv.add_argument("--type", required=True, help="e.g. franka_msgs/action/Grasp")
    srv.add_argument("--result", default="{}", help="JSON of the result every goal gets")
    srv.add_argument("--seconds", type=float, default=600)
    wr = sub.add_parser("writers")
    wr.add_argument("--seconds", type=float, default=600)
    for name in ("bench-pub", "bench-sub"):
        x = sub.add_parser(name)
        x.add_argument("--qos", default="reliable")
        x.add_argument("--rate", type=float, default=30)
        x.add_argument("--seconds", type=float, default=20)
        x.add_argument("--subscribers", type=int, default=1, help="bench-pub starts once this many have matched")
    a = p.parse_args()

    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID") or 0))
    if a.cmd == "writers":
        sys.exit(writers(dp, a.seconds))
    if a.cmd == "action-server":
        sys.exit(action_server(dp, a.action, a.type, a.result, a.seconds))
    if a.cmd.startswith("bench-"):
        sys.exit(bench(a, dp))
    if a.cmd == "sub":
        types = Types(typestore())
        topic = Topic(dp, dds_topic(a.topic), types.get(a.type))
        readers = {a.topic: DataReader(dp, topic, qos=qos(a.qos))}
        print("READY", file=sys.stderr, flush=True)
        sys.exit(receive(dp, readers, {a.topic: a.count}, a.timeout))
    if a.cmd == "sub-bag":
        from rosbags.highlevel import AnyReader
        ts = typestore(a.bag)
        types = Types(ts)
        expected, msgtype, reliability = {}, {}, {}
        with AnyReader([a.bag], default_typestore=ts) as reader:
            for conn in reader.connections:
                if conn.msgcount:
                    expected[conn.topic] = expected.get(conn.topic, 0) + conn.msgcount
                    msgtype[conn.topic] = conn.msgtype
                    offered = getattr(conn.ext, "offered_qos_profiles", None) or []
                    best_effort = any(int(q.reliability.value) == 2 for q in offered)
                    reliability[conn.topic] = "best_effort" if best_effort else "reliable"
        readers = {}
        for topic in expected:
            cls = types.get(msgtype[topic])
            readers[topic] = DataReader(dp, Topic(dp, dds_topic(topic), cls), qos=qos(reliability[topic], 2000))
        print("READY", file=sys.stderr, flush=True)
        sys.exit(receive(dp, readers, expected, a.timeout))
    if a.cmd == "pub":
        types = Types(typestore())
        cls = types.get(a.type)
        if a.as_type:
            pkg, kind, name = a.as_type.split("/")
            cls = dataclasses.dataclass(pytypes.new_class(
                "Impostor", (cls,), {"typename": f"{pkg}::{kind}::dds_::{name}_"}))
        writer = DataWriter(dp, Topic(dp, dds_topic(a.topic), cls), qos=qos(a.qos, 100))
        end = time.time() + a.timeout
        while writer.get_publication_matched_status().current_count == 0:
            if time.time() > end:
                print("no subscriber matched", file=sys.stderr)
                sys.exit(1)
            time.sleep(0.01)
        time.sleep(0.5)  # let the subscriber's side see our writer too
        values = json.loads(a.values_file.read_text() if a.values_file else a.values)
        for value in values:
            sample = types.build(a.type, value)
            if a.as_type:
                sample = cls(**{f.name: getattr(sample, f.name) for f in dataclasses.fields(sample)})
            writer.write(sample)
            time.sleep(1.0 / a.rate)
        time.sleep(1.0)  # reliable repairs before we leave
        print("PUBLISHED", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
