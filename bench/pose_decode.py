"""Cost of decoding one pose datagram (`PoseDecoder.decode`), per format.

    .venv/bin/python bench/pose_decode.py [--n 20000] [--json]

Cases: a full 23-segment MVN body in one datagram (what MVN sends), the same sample split
over 4 datagrams (cost per sample), and a native JSON datagram with both hands. Each
case: warm-up, then `--n` timed calls (perf_counter_ns), p50/p99/max [µs].
"""

from __future__ import annotations

import argparse
import json
import struct
import time

import numpy as np
from _host import cpu_name  # bench/ is the script's folder


def _stats(ns: list[int]) -> dict[str, float]:
    a = np.array(ns, dtype=float) / 1000.0
    return {
        "p50_us": float(np.percentile(a, 50)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
    }


def main() -> None:
    from cafe.io.mvn import encode_mvn_pose
    from cafe.io.native import encode_native_pose
    from cafe.io.pose import PoseDecoder
    from cafe.service import demo

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    body = demo.mvn_segments(3.0)
    single = bytearray(encode_mvn_pose(1, 0, body)[0])
    split = [bytearray(d) for d in encode_mvn_pose(1, 0, body, max_items_per_datagram=6)]
    hands = {s: demo.hand_in_shoulder(s, 3.0) for s in ("left", "right")}
    from scipy.spatial.transform import Rotation

    native_hands = {
        s: (p, Rotation.from_matrix(R).as_quat(scalar_first=True)) for s, (p, R) in hands.items()
    }

    def mvn_single(dec, i):
        struct.pack_into(">I", single, 6, i)
        dec.decode(single)

    def mvn_split(dec, i):
        for d in split:
            struct.pack_into(">I", d, 6, i)
            dec.decode(d)

    natives = [encode_native_pose(i, 0.0, native_hands) for i in range(1, 2 * args.n + 2001)]

    def native(dec, i):
        dec.decode(natives[i])

    results = {}
    for name, fn in (
        ("mvn_23_segments", mvn_single),
        ("mvn_split_4_datagrams", mvn_split),
        ("native_json", native),
    ):
        dec = PoseDecoder(max_datagram=8192)
        for i in range(1, 2001):
            fn(dec, i)
        ns = []
        for i in range(2001, 2001 + args.n):
            t0 = time.perf_counter_ns()
            fn(dec, i)
            ns.append(time.perf_counter_ns() - t0)
        results[name] = _stats(ns)
    out = {"cpu": cpu_name(), "n": args.n, "results": results}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"CPU: {out['cpu']}  (n = {args.n} per case)")
    print(f"{'case':<24}{'p50 [µs]':>10}{'p99 [µs]':>10}{'max [µs]':>10}")
    for name, r in results.items():
        print(f"{name:<24}{r['p50_us']:>10.1f}{r['p99_us']:>10.1f}{r['max_us']:>10.1f}")


if __name__ == "__main__":
    main()
