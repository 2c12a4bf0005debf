"""Time one Feedback encode + decode with E2E through the fast codec.

Run: ``.venv/bin/python benchmarks/codec_roundtrip.py``. Prints the median over several runs
(each the mean of many calls) in microseconds, and the same through cantools for comparison.
"""

from __future__ import annotations

import statistics
import timeit

from can_protocol import codec, e2e
from can_protocol.messages import Feedback

RUNS = 15
CALLS = 20_000


def main() -> None:
    message = Feedback(i_a=12.345, i_b=-6.789, encoder_count=8191)
    encode, decode = codec.encode, codec.decode

    def fast() -> None:
        decode(*encode(message, 7, 1))

    db_message = codec.DATABASE.get_message_by_name("Feedback")
    values = {"crc": 0, "counter": 7, "i_a": 12.345, "i_b": -6.789, "encoder_count": 8191}

    def reference() -> None:
        data = e2e.protect(0x011, db_message.encode(values), 7)
        if e2e.e2e_crc(0x011, data) == data[0]:
            db_message.decode(data)

    fast_us = [t / CALLS * 1e6 for t in timeit.repeat(fast, number=CALLS, repeat=RUNS)]
    ref_us = [t / CALLS * 1e6 for t in timeit.repeat(reference, number=CALLS // 10, repeat=5)]
    ref_us = [t * 10 for t in ref_us]
    print(
        f"fast codec Feedback encode+decode with E2E: median {statistics.median(fast_us):.2f} us"
        f" (min {min(fast_us):.2f}, max {max(fast_us):.2f}, {RUNS} runs x {CALLS} calls)"
    )
    print(f"cantools + e2e reference: median {statistics.median(ref_us):.2f} us")


if __name__ == "__main__":
    main()
