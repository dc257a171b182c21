#!/usr/bin/env python3
"""A DAQ front end in Python: encoder and sample blocks into `frictiond run` over iceoryx2.

It publishes on the iceoryx2 service that `frictiond run` subscribes to (`live.shm_service`,
default `frictiond/blocks`), in the block format of README "DAQ front ends": per revolution of
the crank one encoder block (edge times and index and cam marks) and one block of
angle-clocked samples (the cylinder pressure and the flange torque, one sample per edge).
Either from a wide trace file (first column the crank angle, one column of pressure per cycle,
as `frictiond analyze --csv` reads it), or, without a file, from a built-in motored pressure
trace, so that it runs with nothing but the PyPI package `iceoryx2`.

    python3 examples/daq_frontend.py --csv ../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt \\
        --speed-rpm 1799.9 --torque-nm 18
    python3 examples/daq_frontend.py --cycles 200          # the built-in signal

The edge times are those `frictiond analyze` gives the same file (edge k at
round(k * dt) ns, dt the time of one angle step at the speed), so that `frictiond run` fed by
this front end computes what `analyze` computes. A real front end takes them from its
counter card instead. The values go out in the channels' raw unit: the config's `gain` and
`offset` turn them into engineering units (1 and 0 for bar and N m).
"""

import argparse
import ctypes
import math
import struct
import sys
import time

import iceoryx2 as iox2

# The block format (README "DAQ front ends"; src/sources/shm.rs), version 1.
MAGIC = b"FRSB"
FORMAT_VERSION = 1
KIND_ANGLE, KIND_TIME, KIND_ENCODER = 1, 2, 3
MARK_INDEX, MARK_CAM = 1, 2
HEADER = struct.Struct("<4sHHQQqqIII12x")  # 64 bytes, little-endian, no padding
assert HEADER.size == 64

# The service settings `frictiond run` opens the service with (src/sources/shm.rs). Whichever
# side comes first creates the service; the other opens it and must ask for the same.
SUBSCRIBER_BUFFER = 512
MAX_SUBSCRIBERS = 4
MAX_PUBLISHERS = 4


def encoder_block(seq, first_edge, t_ns, marks):
    """An encoder block: n edge times (i64 ns), then n marks (u8)."""
    n = len(t_ns)
    total = 64 + 9 * n
    head = HEADER.pack(MAGIC, FORMAT_VERSION, KIND_ENCODER, seq, first_edge, 0, 0, 0, n, total)
    return head + struct.pack(f"<{n}q", *t_ns) + bytes(marks)


def angle_block(seq, first_edge, channels, values):
    """An angle-clocked sample block: C channel ids (u16, padded to 4 bytes), then C x N f32
    samples, channel after channel. `values[c]` are channel c's N samples."""
    c, n = len(channels), len(values[0])
    ids = struct.pack(f"<{c}H", *channels)
    ids += b"\0" * (-len(ids) % 4)
    total = 64 + len(ids) + 4 * c * n
    head = HEADER.pack(MAGIC, FORMAT_VERSION, KIND_ANGLE, seq, first_edge, 0, 0, c, n, total)
    data = b"".join(struct.pack(f"<{n}f", *v) for v in values)
    return head + ids + data


def round_half_away(x):
    """Rounds half away from zero, as Rust's f64::round (Python's round() rounds half to
    even), for the non-negative times here."""
    r = math.floor(x)
    return int(r + 1 if x - r >= 0.5 else r)


def read_wide(path):
    """The angles and the cycles (one list of pressures per column) of a wide trace file."""
    angles, columns = [], None
    with open(path) as f:
        for number, line in enumerate(f, 1):
            cells = line.replace(";", " ").replace("\t", " ").replace(",", " ").split()
            if not cells:
                continue
            try:
                row = [float(x) for x in cells]
            except ValueError:
                if not angles:
                    continue  # a header line
                sys.exit(f"{path}:{number}: not a number in {line.strip()!r}")
            if columns is None:
                columns = [[] for _ in row[1:]]
            if len(row) != len(columns) + 1:
                sys.exit(f"{path}:{number}: {len(row)} cells, expected {len(columns) + 1}")
            angles.append(row[0])
            for column, value in zip(columns, row[1:]):
                column.append(value)
    if not angles or not columns:
        sys.exit(f"{path}: no data rows")
    return angles, columns


def motored(cycles, step_deg=0.5):
    """A motored cylinder's pressure (bar) over 720 deg from -180 deg: polytropic compression
    and expansion of the Yanmar geometry, with a little cycle-to-cycle scatter."""
    bore, stroke, conrod, cr = 0.086, 0.075, 0.118, 21.2
    r = stroke / 2
    area = math.pi / 4 * bore**2
    vc = area * stroke / (cr - 1)
    n = round(720 / step_deg)
    angles = [-180 + i * step_deg for i in range(n)]

    def volume(deg):
        th = math.radians(deg)
        x = r * math.cos(th) + math.sqrt(conrod**2 - (r * math.sin(th)) ** 2)
        return vc + area * (r + conrod - x)

    v_bdc = volume(-180)
    out = []
    for k in range(cycles):
        p0 = 1.0 + 0.002 * math.sin(k)
        out.append([p0 * (v_bdc / volume(a)) ** 1.33 if -180 <= a <= 180 else p0 for a in angles])
    return angles, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--csv", help="wide trace file (default: the built-in motored signal)")
    ap.add_argument("--cycles", type=int, default=100, help="cycles of the built-in signal")
    ap.add_argument("--speed-rpm", type=float, default=1800.0)
    ap.add_argument("--torque-nm", type=float,
                    help="constant flange torque (default: 18 with --csv; -5.2 for the built-in "
                         "motored signal, which the dynamometer drives)")
    ap.add_argument("--pressure-channel", type=int, default=0,
                    help="index of the pressure channel in the config's [[channels]]")
    ap.add_argument("--torque-channel", type=int, default=1,
                    help="index of the torque channel (-1: send no torque)")
    ap.add_argument("--service", default="frictiond/blocks", help="live.shm_service")
    ap.add_argument("--root", help="live.shm_root (iceoryx2's root folder), when set")
    ap.add_argument("--rate", type=float, default=1.0,
                    help="multiple of real time to publish at (0: as fast as the queue allows)")
    ap.add_argument("--wait-s", type=float, default=10.0,
                    help="how long to wait for a subscriber before publishing")
    args = ap.parse_args()

    angles, cycles = read_wide(args.csv) if args.csv else motored(args.cycles)
    if args.torque_nm is None:
        args.torque_nm = 18.0 if args.csv else -5.2
    per_cycle = len(angles)
    step = (angles[-1] - angles[0]) / (per_cycle - 1)
    per_rev = round(360 / step)
    if abs(per_cycle * step - 720) > 1e-6 or per_cycle % per_rev:
        sys.exit(f"a cycle of {per_cycle} samples of {step} deg does not cover 720 deg")
    # The encoder's step as the config derives it (360 / edges per revolution), not the file's
    # mean step, so that the times are bit for bit those of `analyze`.
    dt_ns = 360.0 / per_rev / 360 / (args.speed_rpm / 60) * 1e9
    print(f"daq_frontend: {len(cycles)} cycles of {per_cycle} samples ({step:g} deg), "
          f"{args.speed_rpm:g} rpm; set encoder.ppr = {per_rev}, encoder.index_deg = "
          f"{angles[0] % 360:g}, encoder.cam_deg = {angles[0] % 720:g}, cycle.start_deg = "
          f"{angles[0]:g}", file=sys.stderr)

    config = iox2.config.default()
    if args.root:
        config.global_cfg.root_path = iox2.Path.new(args.root.rstrip("/") + "/")
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    service = (
        node.service_builder(iox2.ServiceName.new(args.service))
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .enable_safe_overflow(True)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_publishers(MAX_PUBLISHERS)
        .history_size(0)
        .open_or_create()
    )
    channels = [args.pressure_channel] + ([args.torque_channel] if args.torque_channel >= 0 else [])
    largest = 64 + 4 + 4 * len(channels) * per_rev + 9 * per_rev
    publisher = (
        service.publisher_builder()
        .initial_max_slice_len(largest)
        .allocation_strategy(iox2.AllocationStrategy.Static)
        .create()
    )
    deadline = time.monotonic() + args.wait_s
    while service.dynamic_config.number_of_subscribers == 0:
        if time.monotonic() > deadline:
            sys.exit(f"no subscriber on {args.service!r} after {args.wait_s} s: is frictiond run up?")
        time.sleep(0.05)

    def send(block):
        sample = publisher.loan_slice_uninit(len(block))
        ctypes.memmove(sample.payload_ptr, block, len(block))
        sample.assume_init().send()

    edge, sample_seq, encoder_seq = 0, 0, 0
    started = time.monotonic()
    for cycle in cycles:
        for rev in range(per_cycle // per_rev):
            lo = rev * per_rev
            t_ns = [round_half_away((edge + i) * dt_ns) for i in range(per_rev)]
            marks = [0] * per_rev
            marks[0] = MARK_INDEX | (MARK_CAM if rev == 0 else 0)
            send(encoder_block(encoder_seq, edge, t_ns, marks))
            values = [cycle[lo:lo + per_rev]]
            if args.torque_channel >= 0:
                values.append([args.torque_nm] * per_rev)
            send(angle_block(sample_seq, edge, channels, values))
            encoder_seq, sample_seq, edge = encoder_seq + 1, sample_seq + 1, edge + per_rev
            # Paced by the record time, so that the subscriber's queue never overflows.
            ahead = t_ns[-1] * 1e-9 / args.rate - (time.monotonic() - started) if args.rate else 0
            if ahead > 0:
                time.sleep(ahead)
    print(f"daq_frontend: {encoder_seq + sample_seq} blocks, {edge} edges published", file=sys.stderr)


if __name__ == "__main__":
    main()
