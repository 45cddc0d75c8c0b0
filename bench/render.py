"""Speed of the synthetic renderer: ms per 1024x768 frame, 7 and 30 robots, exact and realistic.

Run: ``.venv/bin/python bench/render.py [--repeats N]``. Prints medians (wall clock, and CPU time
of the process over all threads: OpenCV uses several) and the ratio of the wall-clock medians to two
baselines measured in the same run: a memory copy of one frame (the floor of any frame
producer) and one JPEG encode + decode at quality 90 (what the realistic preset's compression
alone costs).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

# bench/vision.py is named like the package: keep this folder off the import path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from flocklab.scenes import random_walk  # noqa: E402
from vision.degrade import Degradations  # noqa: E402
from vision.markers import default_markers  # noqa: E402
from vision.render import Renderer  # noqa: E402
from vision.rig import synthetic_rig  # noqa: E402


def _median_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU time (this process, all threads) of ``fn``, milliseconds."""
    fn()  # warm caches (rays, floor, gain, noise bank)
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall) * 1e3, statistics.median(cpu) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40, help="timed repetitions per row (default: 40)")
    args = parser.parse_args()
    cams = synthetic_rig()
    frame = np.zeros((768, 1024, 3), np.uint8)
    frame[:] = (150, 158, 164)
    copy_ms, copy_cpu = _median_ms(frame.copy, args.repeats * 5)

    def jpeg() -> np.ndarray:
        return cv2.imdecode(cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 90])[1], cv2.IMREAD_COLOR)

    jpeg_ms, jpeg_cpu = _median_ms(jpeg, args.repeats)
    print(f"{'case':38s} {'median ms':>10s} {'cpu ms':>8s} {'x copy':>8s} {'x jpeg':>8s}")
    print(f"{'baseline: copy one frame':38s} {copy_ms:10.2f} {copy_cpu:8.2f} {1.0:8.1f} {copy_ms / jpeg_ms:8.2f}")
    print(f"{'baseline: JPEG q90 encode+decode':38s} {jpeg_ms:10.2f} {jpeg_cpu:8.2f} {jpeg_ms / copy_ms:8.1f} {1.0:8.2f}")
    for n in (7, 30):
        markers = default_markers(n)
        renderer = Renderer(markers, rng=0)
        worlds = list(itertools.islice(random_walk(n, rng=1), args.repeats + 1))
        it = itertools.cycle(worlds)
        for name, deg in (("none", Degradations.none()), ("realistic", Degradations.realistic())):
            rng = np.random.default_rng(2)
            one = _median_ms(lambda: renderer.render(cams[0], next(it), deg, rng), args.repeats)
            tick = _median_ms(lambda: [renderer.render(c, w, deg, rng) for w in [next(it)] for c in cams], args.repeats)
            for label, (ms, cpu) in ((f"{n} robots, {name}, one frame", one), (f"{n} robots, {name}, two-camera tick", tick)):
                print(f"{label:38s} {ms:10.2f} {cpu:8.2f} {ms / copy_ms:8.1f} {ms / jpeg_ms:8.2f}")

if __name__ == "__main__":
    main()
