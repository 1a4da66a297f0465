#!/usr/bin/env python3
"""The yardstick for `tdp bench bag-echo`: the same job as `tdp bag echo --json` (decode
every message of one topic with the bag's schema, print one JSON line each with byte
arrays over 64 bytes summarised) using the official Python `mcap` + `mcap-ros2-support`.

    mcap_echo.py BAG TOPIC > /dev/null
"""
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(v):
    if isinstance(v, (bytes, bytearray)):
        return f"<{len(v)} bytes>" if len(v) > 64 else list(v)
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "__slots__"):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    return v


def main():
    bag, topic = sys.argv[1], sys.argv[2]
    out = sys.stdout
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, message, decoded in reader.iter_decoded_messages(topics=[topic], log_time_order=False):
            d = {"_log_time_ns": message.log_time}
            d.update(plain(decoded))
            out.write(json.dumps(d) + "\n")


if __name__ == "__main__":
    main()
