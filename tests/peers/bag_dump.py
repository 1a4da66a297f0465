#!/usr/bin/env python3
"""Dump a bag with an independent reader, as JSON lines, for comparison with `tdp bag`.

    bag_dump.py --reader rosbags|mcap BAG            one line per message:
        {"topic": ..., "type": ..., "log_time_ns": ..., "value": {...}}
    bag_dump.py --reader rosbags|mcap --info BAG     {"topics": {name: {"type", "count"}}}

Values use the conventions of `tdp bag echo --json --full`: fields in .msg order, byte
arrays as lists of integers, non-finite floats as "nan" / "inf" / "-inf".
"""
import argparse
import dataclasses
import json
import math
import pathlib
import sys

import numpy as np


TYPESTORE = None


def byte_fields(msgtype):
    """Fields declared `byte`: rosbags decodes them as int8, ROS 2 defines an octet (0-255)."""
    if TYPESTORE is None or msgtype not in TYPESTORE.fielddefs:
        return set()
    names = set()
    for name, (kind, rest) in TYPESTORE.fielddefs[msgtype][1]:
        base = rest if kind == 1 else rest[0][1] if kind in (3, 4) and rest[0][0] == 1 else None
        if base and base[0] == "byte":
            names.add(name)
    return names


def as_octets(v):
    if isinstance(v, np.ndarray):
        return [int(x) & 0xFF for x in v.tolist()]
    return int(v) & 0xFF


def plain(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    if isinstance(v, str):
        return v
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, np.ndarray):
        return [plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if dataclasses.is_dataclass(v):  # rosbags messages: fields per the typestore (not constants)
        msgtype = getattr(v, "__msgtype__", "")
        octets = byte_fields(msgtype)
        names = [n for n, _ in TYPESTORE.fielddefs[msgtype][1]]
        return {n: as_octets(getattr(v, n)) if n in octets else plain(getattr(v, n)) for n in names}
    if hasattr(v, "__slots__"):  # mcap_ros2 dynamic messages
        if not v.__slots__:
            # mcap_ros2 drops the placeholder octet of an empty message that rclpy (and
            # rosbags, and we) show as a field; ROS always writes it as 0.
            return {"structure_needs_at_least_one_member": 0}
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    raise TypeError(f"cannot convert {type(v)}")


def rosbags_messages(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    global TYPESTORE
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        TYPESTORE = reader.typestore
        for conn, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            yield conn.topic, conn.msgtype, timestamp, msg


def mcap_messages(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                yield channel.topic, schema.name, message.log_time, decoded


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--reader", choices=["rosbags", "mcap"], required=True)
    p.add_argument("--info", action="store_true")
    p.add_argument("bag", type=pathlib.Path)
    a = p.parse_args()
    source = rosbags_messages if a.reader == "rosbags" else mcap_messages
    if a.info:
        topics = {}
        for topic, msgtype, _t, _m in source(a.bag):
            t = topics.setdefault(topic, {"type": msgtype, "count": 0})
            t["count"] += 1
        print(json.dumps({"topics": topics}))
        return
    out = sys.stdout
    for topic, msgtype, t, msg in source(a.bag):
        out.write(json.dumps({"topic": topic, "type": msgtype, "log_time_ns": t, "value": plain(msg)}, ensure_ascii=False) + "\n")


if __name__ == "__main__":
    main()
