"""Frames encoded and decoded per second by the Python codec (target: decode >= 50,000 STATE/s).

    .venv/bin/python bench/bench_codec.py [--frames N] [--repeats R]

Also the host's cost of protocol 1.1: decoding STATE_COMPACT frames and expanding them
back into verified States (``StateExpander``), as ``SerialLink.receive`` does.

Each repeat times one pass over N frames; the figures are the median and the worst
(slowest) repeat, so a noisy neighbour shows up as a tail rather than hiding in a mean.
"""

from __future__ import annotations

import argparse
import statistics
import time

from firmware_proto import FrameDecoder, encode
from firmware_proto.codec import Frame
from firmware_proto.expander import StateExpander
from firmware_proto.messages import (
    Cmd,
    DeviceState,
    State,
    StateCompact,
    StateFlags,
    Valve,
    ValveMode,
)


def _state(i: int) -> State:
    valves = tuple(Valve(ValveMode(j % 3), (i + j) % 101) for j in range(16))
    return State(1_000_000 + 5000 * i, i, tuple((i * 7 + j * 61) % 1024 for j in range(16)),
                 i & 0xFFF, i & 0xFFFF, 999_000 + 5000 * i, valves, DeviceState.ARMED,
                 StateFlags.CMD_APPLIED)


def _rate(fn, n: int, repeats: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates), min(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    n = args.frames
    states = [_state(i) for i in range(n)]
    cmds = [Cmd(i, s.applied) for i, s in enumerate(states)]
    stream = b"".join(encode(s, 1, i & 0xFFFF) for i, s in enumerate(states))
    chunks = [stream[i : i + 4096] for i in range(0, len(stream), 4096)]

    def enc_state() -> None:
        for i, s in enumerate(states):
            encode(s, 1, i & 0xFFFF)

    def enc_cmd() -> None:
        for i, c in enumerate(cmds):
            encode(c, 1, i & 0xFFFF)

    def dec_state() -> None:
        dec = FrameDecoder()
        got = 0
        for ch in chunks:
            got += len(dec.feed(ch))
        assert got == n, (got, n)

    # 1.1: sample i applies the CMD the host sent as frame i (header seq i), the stream
    # starting from a full STATE, as a device sends it; the expander knows every CMD
    compact = [encode(states[0], 1, 0)] + [
        encode(StateCompact.of(State(s.t_us, s.sample_seq, s.adc, s.di, i, s.cmd_t_us,
                                     s.applied, s.state, s.flags), safe_outputs=False),
               1, i) for i, s in enumerate(states[1:65535], start=1)]
    cstream = b"".join(compact)
    cchunks = [cstream[i : i + 4096] for i in range(0, len(cstream), 4096)]
    sent = [Frame(1, i, c) for i, c in enumerate(cmds[:65535])]

    def dec_expand() -> None:
        dec = FrameDecoder()
        exp = StateExpander(history=len(sent))
        for f in sent:
            exp.sent(f)
        got = 0
        for ch in cchunks:
            got += len(exp.expand(dec.feed(ch)))
        assert got == len(compact) and exp.counters.dropped == 0, (got, exp.counters)

    print(f"Python codec, {n} frames x {args.repeats} repeats "
          f"(STATE frame = {len(stream) // n} bytes on the wire)")
    for name, fn, count in [("decode STATE", dec_state, n), ("encode STATE", enc_state, n),
                            ("encode CMD", enc_cmd, n),
                            ("decode+expand STATE_COMPACT", dec_expand, len(compact))]:
        med, worst = _rate(fn, count, args.repeats)
        print(f"  {name:27s} median {med:10,.0f} frames/s   slowest repeat {worst:10,.0f} "
              "frames/s"
              f"   ({1e6 / med:5.1f} us/frame)")
    med, _ = _rate(dec_state, n, args.repeats)
    verdict = "PASS" if med >= 50_000 else "FAIL"
    print(f"target decode >= 50,000 STATE/s: {verdict} ({med:,.0f})")


if __name__ == "__main__":
    main()
