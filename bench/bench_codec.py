"""Benchmark: encode + decode of a 1081-beam LaserScan (budget ≤ 10 µs, DESIGN.md §6)."""

from __future__ import annotations

import numpy as np

from bench.common import report, timeit
from common.contract import codec
from common.contract.messages import LaserScan, PeopleTracks, PersonTrack


def main() -> None:
    scan = LaserScan(stamp=1.0, angle_min=-2.356, angle_max=2.356, angle_increment=4.712 / 1080, range_min=0.1,
                     range_max=30.0, ranges=np.random.default_rng(0).uniform(0.1, 30, 1081).astype(np.float32))
    data = codec.encode(scan)

    def batch(fn, n=100):
        def run():
            for _ in range(n):
                fn()
        return run

    n = 100
    rt = timeit(batch(lambda: codec.decode(codec.encode(scan), LaserScan), n), repeat=200, warmup=5) / n
    report("codec_scan_1081_encode_decode", rt, unit="us", budget=10.0, sizes={"beams": 1081, "bytes": len(data)})
    report("codec_scan_1081_encode", timeit(batch(lambda: codec.encode(scan), n), repeat=200) / n, unit="us")
    report("codec_scan_1081_decode", timeit(batch(lambda: codec.decode(data, LaserScan), n), repeat=200) / n, unit="us")
    tracks = PeopleTracks(stamp=1.0, tracks=[PersonTrack(track_id=i, x=1.0, y=2.0, vx=0.0, vy=0.0) for i in range(10)])
    report("codec_tracks_10_encode_decode", timeit(batch(lambda: codec.decode(codec.encode(tracks), PeopleTracks), n),
                                                   repeat=100) / n, unit="us", sizes={"tracks": 10})


if __name__ == "__main__":
    main()
