#!/usr/bin/env python3
"""An independent reader of frictiond MCAP recordings, built only on the PyPI `mcap` package,
`json` and `struct`, following the layouts documented in src/recording/codec.rs.

    python3 tests/read_mcap.py FILE.mcap EXPECTED.json

decodes every message of every topic and checks the message count per topic, the first
encoder block's first_edge and first timestamp, the first sample block's first sample and the
last cycle's fmep_bar against EXPECTED.json. Exit 0 when everything matches, 1 otherwise.
"""

import json
import math
import struct
import sys

try:
    from mcap.reader import make_reader
except ImportError:
    sys.exit("error: the Python package `mcap` is missing: pip install mcap")


def decode_encoder(data):
    version, seq, first_edge, n, m = struct.unpack_from("<HQQQQ", data, 0)
    if version != 1:
        raise ValueError(f"encoder format version {version}, expected 1")
    header = struct.calcsize("<HQQQQ")
    if len(data) != header + 8 * n + m:
        raise ValueError(f"encoder block of {len(data)} bytes, expected {header + 8 * n + m}")
    t_ns = struct.unpack_from(f"<{n}q", data, header)
    marks = data[header + 8 * n:]
    return {"seq": seq, "first_edge": first_edge, "t_ns": t_ns, "marks": bytes(marks)}


def decode_samples(data):
    version, clock = struct.unpack_from("<HB", data, 0)
    if version != 1:
        raise ValueError(f"samples format version {version}, expected 1")
    pos = 3
    seq, block_seq = struct.unpack_from("<QQ", data, pos)
    pos += 16
    if clock == 0:
        (first_edge,) = struct.unpack_from("<Q", data, pos)
        pos += 8
        clock_fields = {"first_edge": first_edge}
    elif clock == 1:
        t0_ns, dt_ns = struct.unpack_from("<qq", data, pos)
        pos += 16
        clock_fields = {"t0_ns": t0_ns, "dt_ns": dt_ns}
    else:
        raise ValueError(f"clock kind {clock}, expected 0 or 1")
    c, spc, v = struct.unpack_from("<IQQ", data, pos)
    pos += 20
    if len(data) != pos + 2 * c + 4 * v:
        raise ValueError(f"sample block of {len(data)} bytes, expected {pos + 2 * c + 4 * v}")
    channels = struct.unpack_from(f"<{c}H", data, pos)
    pos += 2 * c
    samples = struct.unpack_from(f"<{v}f", data, pos)
    return {"seq": seq, "block_seq": block_seq, "clock": clock, **clock_fields,
            "channels": channels, "samples_per_channel": spc, "data": samples}


DECODERS = {
    "/raw/encoder": decode_encoder,
    "/raw/samples": decode_samples,
    "/raw/scalar": json.loads,
    "/raw/can": json.loads,
    "/raw/event": json.loads,
    "/results/cycle": json.loads,
    "/results/trace": json.loads,
    "/results/operating_point": json.loads,
}


def same(a, b):
    if a is None or b is None:
        return a is b
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def main(argv):
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 1
    with open(argv[2]) as f:
        expected = json.load(f)
    counts = {}
    first_encoder = first_samples = last_cycle = None
    with open(argv[1], "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            decoded = DECODERS[topic](message.data)
            counts[topic] = counts.get(topic, 0) + 1
            if topic == "/raw/encoder" and first_encoder is None:
                first_encoder = decoded
            elif topic == "/raw/samples" and first_samples is None:
                first_samples = decoded
            elif topic == "/results/cycle":
                last_cycle = decoded
            if topic in ("/raw/scalar", "/raw/can", "/raw/event"):
                assert message.sequence == decoded["seq"] & 0xFFFFFFFF, "sequence field"
            if topic == "/raw/encoder":
                assert message.log_time == max(decoded["t_ns"][0], 0), "encoder log_time"

    problems = []
    want_counts = {k: v for k, v in expected["messages_per_topic"].items() if v}
    if counts != want_counts:
        problems.append(f"messages per topic {counts}, expected {want_counts}")
    checks = [
        ("first encoder first_edge", first_encoder and first_encoder["first_edge"],
         expected["first_encoder_first_edge"]),
        ("first encoder first t_ns", first_encoder and first_encoder["t_ns"][0],
         expected["first_encoder_first_t_ns"]),
        # The f32 sample travels through JSON as its shortest f32 text; compare as f32.
        ("first samples first sample",
         first_samples and struct.unpack("<f", struct.pack("<f", first_samples["data"][0]))[0],
         struct.unpack("<f", struct.pack("<f", expected["first_samples_first_sample"]))[0]),
        ("last cycle fmep_bar", last_cycle and last_cycle["fmep_bar"],
         expected["last_cycle_fmep_bar"]),
    ]
    for name, got, want in checks:
        if not same(got, want):
            problems.append(f"{name}: {got!r}, expected {want!r}")
    for p in problems:
        print(f"MISMATCH {p}", file=sys.stderr)
    print(f"{argv[1]}: {sum(counts.values())} messages decoded: "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
          + ("; all checks passed" if not problems else f"; {len(problems)} problems"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
