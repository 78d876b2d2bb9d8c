"""Time the synthetic renderer on one CPU thread (ms per frame).

Usage: python scripts/benchmark_synthetic.py [--width 640] [--height 192] [--frames 10]

Pins the BLAS/OpenMP thread pools to one thread before numpy is imported, builds one world
(KITTI-like camera, 4 moving cars and a lead car) and reports the median time per rendered
frame, with and without 2x2 supersampling, and for the 64-beam lidar scan.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402

from monopp.data.synthetic.lidar import LIDAR_AZIMUTH_STEPS, _lidar_scan  # noqa: E402
from monopp.data.synthetic.render import _render  # noqa: E402
from monopp.data.synthetic.rig import KITTI_INTRINSICS, _intrinsics  # noqa: E402
from monopp.data.synthetic.world import _build_world, _Params  # noqa: E402


def _median_ms(fn, repeats: int) -> float:
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        fn(k)
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    params = _Params(num_frames=args.frames, moving_objects=4, lead_car=True)
    start = time.perf_counter()
    world = _build_world([0, 0], params)
    build_ms = 1000.0 * (time.perf_counter() - start)
    K = _intrinsics(args.width, args.height, KITTI_INTRINSICS)
    _render(world, 0, K, args.width, args.height, 1)  # warm-up
    size = f"{args.width}x{args.height}"
    print(f"world build: {build_ms:.1f} ms ({world.num_boxes} boxes)")
    for ss in (1, 2):
        ms = _median_ms(
            lambda k, ss=ss: _render(world, k, K, args.width, args.height, ss),
            args.frames,
        )
        print(f"render {size}, supersample {ss}: {ms:.1f} ms/frame (1 thread)")
    ms = _median_ms(lambda k: _lidar_scan(world, k, K, args.width, args.height),
                    args.frames)
    print(f"lidar scan (64 x {LIDAR_AZIMUTH_STEPS} rays): {ms:.1f} ms/frame")


if __name__ == "__main__":
    main()
