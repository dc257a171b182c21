#!/usr/bin/env python3
"""An independent reader of frictiond MCAP recordings, built only on the PyPI packages `mcap`
and `mcap-protobuf-support` (with `protobuf`), `json` and `struct`, following the schemas the
file carries and the layouts documented in src/recording/codec.rs.

    python3 tests/read_mcap.py FILE.mcap EXPECTED.json

decodes every message of every topic and checks the message count per topic, the encodings of
the raw topics, the `sequence` field of every raw message, and the content of the first
encoder block, sample block, CAN frame and scalar and of the last cycle against EXPECTED.json.
Raw format 2 (the raw topics as protobuf) is decoded by mcap-protobuf-support from the
FileDescriptorSet in the file's schema records; raw format 1 (`x-frictiond-le` blocks and
JSON) with `struct` and `json`. Exit 0 when everything matches, 1 otherwise.
"""

import json
import math
import struct
import sys

try:
    from mcap.decoder import DecoderFactory as McapDecoderFactory
    from mcap.reader import make_reader
except ImportError:
    sys.exit("error: the Python package `mcap` is missing: pip install mcap")
try:
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
except ImportError:
    sys.exit("error: the Python package `mcap-protobuf-support` is missing: "
             "pip install mcap-protobuf-support")

RAW_TOPICS = ("/raw/encoder", "/raw/samples", "/raw/scalar", "/raw/can", "/raw/event")
# Raw format 2: the protobuf message of each raw topic.
PROTO_MESSAGES = {
    "/raw/encoder": "frictiond.raw.EncoderBlock",
    "/raw/samples": "frictiond.raw.SampleBlock",
    "/raw/scalar": "frictiond.raw.ScalarSample",
    "/raw/can": "frictiond.raw.CanFrame",
    "/raw/event": "frictiond.raw.OperatorEvent",
}


def decode_encoder_v1(data):
    version, seq, first_edge, n, m = struct.unpack_from("<HQQQQ", data, 0)
    if version != 1:
        raise ValueError(f"encoder format version {version}, expected 1")
    header = struct.calcsize("<HQQQQ")
    if len(data) != header + 8 * n + m:
        raise ValueError(f"encoder block of {len(data)} bytes, expected {header + 8 * n + m}")
    t_ns = struct.unpack_from(f"<{n}q", data, header)
    marks = data[header + 8 * n:]
    return {"seq": seq, "first_edge": first_edge, "t_ns": list(t_ns), "marks": bytes(marks)}


def decode_samples_v1(data):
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
            "channels": list(channels), "samples_per_channel": spc, "data": list(samples)}


def scalar_v1(text):
    s = json.loads(text)
    if s["value"] is None:
        # A NaN or infinity: its f64 bits in hex.
        s["value"] = struct.unpack("<d", int(s["value_bits"], 16).to_bytes(8, "little"))[0]
    return s


class JsonDecoderFactory(McapDecoderFactory):
    """The `json` topics: the results, and the raw topics of raw format 1."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json":
            return None
        if schema is not None and schema.name == "frictiond.ScalarSample":
            return scalar_v1
        return json.loads


class LayoutDecoderFactory(McapDecoderFactory):
    """Raw format 1's `x-frictiond-le` blocks, by their schema name."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "x-frictiond-le" or schema is None:
            return None
        return {"frictiond.EncoderBlock": decode_encoder_v1,
                "frictiond.SampleBlock": decode_samples_v1}.get(schema.name)


def from_proto(topic, m):
    """A protobuf message of raw format 2 as the same dict raw format 1 decodes to."""
    if topic == "/raw/encoder":
        return {"seq": m.seq, "first_edge": m.first_edge, "t_ns": list(m.t_ns),
                "marks": bytes(m.marks)}
    if topic == "/raw/samples":
        d = {"seq": m.seq, "block_seq": m.block_seq, "clock": m.clock,
             "channels": list(m.channels), "samples_per_channel": m.samples_per_channel,
             "data": list(m.data)}
        if m.clock == 0:
            d["first_edge"] = m.first_edge
        else:
            d.update(t0_ns=m.t0_ns, dt_ns=m.dt_ns)
        return d
    if topic == "/raw/scalar":
        return {"seq": m.seq, "t_ns": m.t_ns, "channel": m.channel, "value": m.value}
    if topic == "/raw/can":
        return {"seq": m.seq, "interface": m.interface, "id": m.id, "flags": m.flags,
                "data": list(m.data), "t_ns": m.t_ns,
                "hw_t_ns": m.hw_t_ns if m.HasField("hw_t_ns") else None}
    if topic == "/raw/event":
        return {"seq": m.seq, "t_ns": m.t_ns, "kind": m.kind, "text": m.text}
    raise ValueError(f"protobuf message on {topic}, which is not a raw topic")


def f32(x):
    """x rounded to f32, as the samples are stored."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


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
    raw_format = expected.get("raw_format", "2")
    counts = {}
    first = {}
    last_cycle = None
    problems = []
    with open(argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[
            ProtobufDecoderFactory(), JsonDecoderFactory(), LayoutDecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic in RAW_TOPICS:
                if raw_format == "2":
                    want = ("protobuf", "protobuf", PROTO_MESSAGES[topic])
                    got = (channel.message_encoding, schema.encoding, schema.name)
                    if got != want and counts[topic] == 1:
                        problems.append(f"{topic}: encodings and schema {got}, expected {want}")
                    decoded = from_proto(topic, decoded)
                if topic not in first:
                    first[topic] = decoded
                if message.sequence != decoded["seq"] & 0xFFFFFFFF:
                    problems.append(f"{topic}: sequence {message.sequence}, payload seq "
                                    f"{decoded['seq']}")
            if topic == "/results/cycle":
                last_cycle = decoded
            if topic == "/raw/encoder":
                assert message.log_time == max(decoded["t_ns"][0], 0), "encoder log_time"

    want_counts = {k: v for k, v in expected["messages_per_topic"].items() if v}
    if counts != want_counts:
        problems.append(f"messages per topic {counts}, expected {want_counts}")
    enc = first.get("/raw/encoder")
    smp = first.get("/raw/samples")
    checks = [
        ("first encoder block", enc and {k: enc[k] for k in ("seq", "first_edge")},
         expected["first_encoder"] and {k: expected["first_encoder"][k]
                                        for k in ("seq", "first_edge")}),
        ("first encoder t_ns", enc and enc["t_ns"], expected["first_encoder"]["t_ns"]),
        ("first encoder marks", enc and list(enc["marks"]), expected["first_encoder"]["marks"]),
        ("first samples header",
         smp and {k: smp.get(k) for k in ("seq", "block_seq", "first_edge", "channels",
                                          "samples_per_channel")},
         {k: expected["first_samples"].get(k) for k in ("seq", "block_seq", "first_edge",
                                                       "channels", "samples_per_channel")}),
        ("first samples count", smp and len(smp["data"]), expected["first_samples"]["count"]),
        # The f32 samples travel through JSON as their shortest f32 text; compare as f32.
        ("first samples first sample", smp and smp["data"][0],
         f32(expected["first_samples"]["first"])),
        ("first samples last sample", smp and smp["data"][-1],
         f32(expected["first_samples"]["last"])),
        ("first CAN frame", first.get("/raw/can"), expected.get("first_can")),
        ("first scalar", first.get("/raw/scalar"), expected.get("first_scalar")),
        ("last cycle fmep_bar", last_cycle and last_cycle["fmep_bar"],
         expected["last_cycle_fmep_bar"]),
    ]
    for name, got, want in checks:
        if isinstance(got, dict) and isinstance(want, dict):
            got = {k: got.get(k) for k in want}
            ok = all(same(got[k], want[k]) for k in want)
        else:
            ok = same(got, want)
        if not ok:
            problems.append(f"{name}: {got!r}, expected {want!r}")
    for p in problems:
        print(f"MISMATCH {p}", file=sys.stderr)
    print(f"{argv[1]}: {sum(counts.values())} messages decoded (raw format {raw_format}): "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
          + ("; all checks passed" if not problems else f"; {len(problems)} problems"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
