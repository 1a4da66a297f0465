#!/usr/bin/env python3
"""CDR reference fixtures from an independent implementation: the `rosbags` typestore.

For every message type of tdp_msgs (the .msg files under msgs/), builds several values
(empty sequences and strings, unicode, odd lengths that shift alignment, extreme numbers),
serializes them with rosbags' CDR serializer and prints one JSON object per line:

    {"type": "sensor_msgs/msg/Image", "case": 0, "value": {...}, "cdr": "000100..."}

Standard types use rosbags' own ROS 2 Humble definitions (so our .msg files are checked
too); tdp_msgs and franka_msgs types are registered from our .msg/.action files.
"""
import json
import pathlib
import random
import sys

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype

ROOT = pathlib.Path(__file__).resolve().parents[2]
MSGS = ROOT / "msgs"
CASES = 6


def our_types():
    """(ros name, text) of every type tdp_msgs generates, action parts split."""
    found = []
    for path in sorted((MSGS / "msg").glob("*.msg")):
        found.append((f"tdp_msgs/msg/{path.stem}", path.read_text()))
    for pkg in sorted((MSGS / "interfaces").iterdir()):
        if not pkg.is_dir():
            continue
        for path in sorted((pkg / "msg").glob("*.msg")):
            found.append((f"{pkg.name}/msg/{path.stem}", path.read_text()))
        for path in sorted((pkg / "action").glob("*.action")):
            parts = [""]
            for line in path.read_text().splitlines():
                if line.strip() == "---":
                    parts.append("")
                else:
                    parts[-1] += line + "\n"
            for suffix, text in zip(["Goal", "Result", "Feedback"], parts):
                found.append((f"{pkg.name}/action/{path.stem}_{suffix}", text))
    return found


INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1), "uint8": (0, 2**8 - 1), "byte": (0, 255), "char": (0, 255),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1), "uint64": (0, 2**64 - 1),
}
NUMPY = {
    "bool": np.bool_, "int8": np.int8, "uint8": np.uint8, "byte": np.uint8, "char": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}
STRINGS = ["", "a", "ab", "abc", "frame", "héllo wörld ✓", "日本語のテキスト", "x" * 17]


class Gen:
    def __init__(self, ts, case):
        self.ts = ts
        self.case = case
        self.rng = random.Random(1000 + case)

    def seq_len(self, octets=False):
        if self.case == 0:
            return 0  # every sequence empty
        return self.rng.randint(0, 37 if octets else 3)

    def string(self):
        if self.case == 0:
            return ""
        if self.case == 1:
            return STRINGS[5 + self.rng.randint(0, 1)]
        return self.rng.choice(STRINGS)

    def base(self, name):
        r = self.rng
        if name == "bool":
            return r.random() < 0.5
        if name == "string":
            return self.string()
        if name in INT_RANGES:
            lo, hi = INT_RANGES[name]
            return r.choice([lo, hi, 0, r.randint(lo, hi)]) if self.case >= 2 else r.randint(lo, hi)
        if name == "float32":
            return float(np.float32(r.choice([0.0, -0.0, 1.5, 3.4e38, 1e-30, r.uniform(-1e3, 1e3)])))
        if name == "float64":
            return r.choice([0.0, -0.0, 0.1, 1e300, 5e-324, r.uniform(-1e6, 1e6)])
        raise ValueError(name)

    def node(self, desc):
        """(python value for rosbags, json value)."""
        kind, rest = desc
        if kind == Nodetype.BASE:
            name = rest[0]
            v = self.base(name)
            return v, v
        if kind == Nodetype.NAME:
            return self.message(rest)
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            elem, count = rest
            octets = elem[0] == Nodetype.BASE and elem[1][0] in ("uint8", "byte", "char")
            n = count if kind == Nodetype.ARRAY else min(self.seq_len(octets), count or 10**9)
            items = [self.node(elem) for _ in range(n)]
            py = [p for p, _ in items]
            js = [j for _, j in items]
            if elem[0] == Nodetype.BASE and elem[1][0] != "string":
                py = np.array(py, dtype=NUMPY[elem[1][0]])
            return py, js
        raise ValueError(desc)

    def message(self, typename):
        _consts, fields = self.ts.fielddefs[typename]
        kwargs, js = {}, {}
        for name, desc in fields:
            py, j = self.node(desc)
            kwargs[name] = py
            js[name] = j
        return self.ts.types[typename](**kwargs), js


def main():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ours = our_types()
    custom = {}
    for name, text in ours:
        if name.startswith(("tdp_msgs/", "franka_msgs/")):
            custom.update(get_types_from_msg(text, name))
    ts.register(custom)
    missing = [n for n, _ in ours if n not in ts.fielddefs]
    if missing:
        sys.exit(f"rosbags Humble typestore lacks {missing}")
    out = sys.stdout
    for name, _ in ours:
        for case in range(CASES):
            msg, js = Gen(ts, case).message(name)
            cdr = bytes(ts.serialize_cdr(msg, name))
            out.write(json.dumps({"type": name, "case": case, "value": js, "cdr": cdr.hex()}, ensure_ascii=False) + "\n")


if __name__ == "__main__":
    main()
