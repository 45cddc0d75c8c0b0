"""Speed, memory and identity soak of the tracker on rendered 1024x768 frames.

Run ``.venv/bin/python bench/vision.py`` (a few minutes). It prints, for 7 and 30 robots, on
the reference rig (1024x768, 0.78 px/mm) and on the wide rig (1280x720, 0.45 px/mm,
``vision.rig.wide_rig``), the median, 90th and 99th percentiles, maximum and mean milliseconds of

* ``copy``: copying one frame (the floor: no detector can be faster than touching it once);
* ``naive``: the baseline, BGR->HSV then one ``inRange`` + ``connectedComponentsWithStats`` per
  colour (what a colour-per-pass detector does);
* ``detect full``: :func:`vision.detect.detect` on one whole frame (find + refine);
* ``detect windows``: the same with target positions (the tracker's predicted discs);
* ``re-acquisition search``: :func:`vision.detect.search_candidates` on both cameras' frames, the
  coarse look for blobs nothing tracked explains that every windowed tick pays;
* ``tick windowed``: one two-camera :meth:`vision.tracker.Tracker.process` end to end on moving
  robots with the default settings, over the ticks where both cameras measured only windows
  around the predictions (plus the per-tick search);
* ``tick all``: the same over every tick of the run, whatever it did (windows, regions looked at
  at full resolution around unexplained blobs or missed robots, a whole-frame fallback): its
  p99, max and mean are what a loop pays at worst and on average;
* ``tick full every 10``: every tick of the run with the whole-frame pass every 10 ticks
  (``full_frame_every=10``, the former schedule), for comparison;
* ``tick full every tick``: the same with whole-frame detection at every tick;
* with ``--threads``, ``tick all, threads``: ``tick all`` with ``TrackerConfig(threads=True)``;

with the median's ratio to the naive baseline measured in the same run. OpenCV runs on one
thread (``cv2.setNumThreads(1)``). Options:

``--memory-ticks N``
    Run N two-camera ticks (robots driving a circle, one period of frames rendered once and
    replayed with advancing timestamps) under ``tracemalloc`` and print the peak traced memory
    over the first 100 ticks and over all N (the issue asks N = 10 000: peak within 50 MB).
``--soak N``
    Render N ticks of moving robots and count identity swaps (a reported robot more than 1 cm
    from its own true position), robots seen by a camera but not reported, and the pose errors.
``--robots N``, ``--no-speed``
    Fleet of the memory run and the soak; skip the speed table.
``--threads``
    Also time the ticks with the second camera in a worker thread.
``--baseline TREE``
    Also time the ticks of the tracker of another source tree (``git worktree add /tmp/old
    COMMIT``), with its own defaults, its passes interleaved with this tree's in the same
    process: ``baseline windowed`` gives the ratio of the two medians.
``--cpu``, ``--rounds N``, ``--ticks N``, ``--repeat N``
    Time the speed table in this process's CPU time, all its threads (for a loaded machine); passes of the tracker
    over the rendered ticks; ticks rendered per fleet; repetitions of the single-frame stages.

The issue's long runs: ``bench/vision.py --no-speed --memory-ticks 10000 --soak 10000 --robots 30``
(about 25 minutes on an idle 2-core machine).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import itertools
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

# This script is named like the package it measures: keep its own folder off the import path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from calibration.camera import CameraModel  # noqa: E402

from flocklab.scenes import random_walk  # noqa: E402
from vision.degrade import Degradations  # noqa: E402
from vision.detect import ColourTable, detect, search_candidates  # noqa: E402
from vision.frames import Frame  # noqa: E402
from vision.markers import MarkerConfig, default_markers  # noqa: E402
from vision.motion import circle_motion  # noqa: E402
from vision.render import Renderer  # noqa: E402
from vision.rig import WIDE_TABLE_M, synthetic_rig, wide_rig  # noqa: E402
from vision.tracker import Tracker, TrackerConfig  # noqa: E402

CAMS = synthetic_rig()
#: The clock of the speed table: wall time, or with ``--cpu`` this process's CPU time (steadier on
#: a loaded machine: it leaves out the time other processes hold the cores).
CLOCK: list[Callable[[], float]] = [time.perf_counter]


def naive(image: np.ndarray, markers: MarkerConfig) -> int:
    """The baseline: one inRange + connectedComponentsWithStats per colour."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    found = 0
    for c in markers.colours.values():
        lo_h = (c.hue_deg - c.hue_tol_deg) % 360 / 2
        hi_h = (c.hue_deg + c.hue_tol_deg) % 360 / 2
        s, v = int(c.sat_min * 255), int(c.val_min * 255)
        if lo_h <= hi_h:
            mask = cv2.inRange(hsv, (lo_h, s, v), (hi_h, 255, 255))
        else:  # red wraps around 0
            mask = cv2.inRange(hsv, (lo_h, s, v), (180, 255, 255)) | cv2.inRange(hsv, (0, s, v), (hi_h, 255, 255))
        n, _, _, _ = cv2.connectedComponentsWithStats(mask, None, None, None, 8, cv2.CV_32S)
        found += n - 1
    return found


def percentiles(ms: list[float]) -> tuple[float, float, float, float, float]:
    """Median, 90th and 99th percentiles, maximum and mean of ``ms`` (NaN when empty)."""
    if not ms:
        return (float("nan"),) * 5
    return (statistics.median(ms), float(np.percentile(ms, 90)), float(np.percentile(ms, 99)), max(ms),
            statistics.fmean(ms))


@dataclass
class Ticks:
    """Milliseconds of the windowed ticks (both cameras measured windows only) and of all ticks
    of a tracker's passes over the rendered ticks, and what the ticks of its first pass did: how
    many camera-ticks searched regions, and the whole frame."""

    windowed: list[float] = field(default_factory=list)
    every: list[float] = field(default_factory=list)
    regions: int = 0
    whole: int = 0


def timed_ticks(factories: Sequence[Callable[[], Tracker]], frames: list[list[Frame]], rounds: int) -> list[Ticks]:
    """:class:`Ticks` of fresh trackers from each factory over ``frames``, ``rounds`` passes each,
    the factories' passes interleaved (so that a changing load weighs on all alike)."""
    out = [Ticks() for _ in factories]
    for r in range(rounds):
        for make, ticks in zip(factories, out, strict=True):
            t = make()
            for k, pair in enumerate(frames):
                t0 = CLOCK[0]()
                t.process(pair)
                ms = (CLOCK[0]() - t0) * 1e3
                regions = [getattr(c, "regions", 0) > 0 and not c.full_frame for c in t.last]
                if r == 0 and k >= 2:
                    ticks.regions += sum(regions)
                    ticks.whole += sum(c.full_frame for c in t.last)
                if k >= 2:  # the first tick searches whole frames (nothing tracked yet)
                    ticks.every.append(ms)
                    if not any(c.full_frame for c in t.last) and not any(regions):
                        ticks.windowed.append(ms)
            if hasattr(t, "close"):
                t.close()
    return out


def baseline_tracker(tree: str) -> tuple[Callable[..., Tracker], type, Callable[[int], MarkerConfig]]:
    """``Tracker``, ``TrackerConfig`` and ``default_markers`` of another source tree (e.g. a
    ``git worktree`` of an older commit), imported beside this tree's own modules."""
    packages = ("vision", "calibration")
    mine = {k: m for k, m in sys.modules.items() if k.split(".")[0] in packages}
    for k in mine:
        del sys.modules[k]
    sys.path.insert(0, str(Path(tree).resolve()))
    try:
        tracker = importlib.import_module("vision.tracker")
        markers = importlib.import_module("vision.markers")
    finally:
        sys.path.pop(0)
        for k in [k for k in sys.modules if k.split(".")[0] in packages]:
            del sys.modules[k]
        sys.modules.update(mine)
    return tracker.Tracker, tracker.TrackerConfig, markers.default_markers


def speed_table(repeat: int, ticks: int, rounds: int, threads: bool, baseline: tuple | None = None) -> None:
    print(f"{'rig':<9} {'robots':>6} {'stage':<22} {'median':>8} {'p90':>8} {'p99':>8} {'max':>8} {'mean':>8} "
          f"{'x naive':>8}  (ms)")
    rigs = (("1024x768", CAMS, (1.6, 1.0)), ("1280x720", wide_rig(), WIDE_TABLE_M))
    for (rig, cams, arena), n in itertools.product(rigs, (7, 30)):
        markers = default_markers(n)
        renderer = Renderer(markers, table=arena, rng=n)
        table = ColourTable(markers.colours)
        worlds = list(itertools.islice(
            random_walk(markers.ids, table=arena, speed=0.12, min_separation=0.08, rng=n), ticks))
        rng = np.random.default_rng(n)
        frames = [[Frame(renderer.render(c, w, Degradations.realistic(), rng).image, w.t, c.name, k) for c in cams]
                  for k, w in enumerate(worlds)]
        image = frames[0][0].image
        tracker = Tracker(cams, markers)
        full_cfg = tracker.find_config
        win_cfg = tracker.window_config
        truth = renderer.truth(cams[0], worlds[0])
        vis = truth.visible
        targets = np.concatenate([truth.body_px[vis], truth.heading_px[vis]])
        targets = targets + rng.normal(0, 2.0, targets.shape)
        def row(name: str, ms: tuple[float, ...], note: str = "") -> None:
            print(f"{rig:<9} {n:>6} {name:<22} " + " ".join(f"{x:8.3f}" for x in ms) + f" {ms[0] / base:8.3f}  {note}")

        def each(fn: Callable[[], object]) -> tuple[float, ...]:
            out = []
            for _ in range(repeat):
                t0 = CLOCK[0]()
                fn()
                out.append((CLOCK[0]() - t0) * 1e3)
            return percentiles(out)

        naive_ms = each(lambda: naive(image, markers))
        base = naive_ms[0]
        row("copy", each(image.copy))
        row("naive", naive_ms)
        row("detect full", each(lambda: detect(image, table, full_cfg)))
        row("detect windows", each(lambda: detect(image, table, win_cfg, targets=targets)))
        # Re-acquisition every tick: the coarse search of both cameras' frames for blobs that
        # nothing tracked explains (part of every windowed tick).
        search = tracker.search_step
        row("re-acquisition search", each(lambda: [search_candidates(f.image, table, full_cfg, search) for f in frames[1]]),
            "(2 cameras)")
        configs = [TrackerConfig(), TrackerConfig(full_frame_every=10), TrackerConfig(full_frame_every=1)]
        configs += [TrackerConfig(threads=True)] if threads else []
        factories: list[Callable[[], Tracker]] = [functools.partial(Tracker, cams, markers, c) for c in configs]
        if baseline is not None:
            make, make_config, make_markers = baseline
            factories.append(functools.partial(make, cams, make_markers(n), make_config()))
        runs = timed_ticks(factories, frames, rounds)
        new, old, full = runs[:3]
        frames_n = 2 * (len(frames) - 2)
        row("tick windowed", percentiles(new.windowed), "(2 cameras; windows and search only)")
        row("tick all", percentiles(new.every),
            f"(2 cameras; every tick; of {frames_n} frames {new.regions} with regions, {new.whole} whole)")
        row("tick full every 10", percentiles(old.every), f"(2 cameras; every tick; {old.whole} whole frames)")
        row("tick full every tick", percentiles(full.every), "(2 cameras; full_frame_every=1)")
        if threads:
            row("tick all, threads", percentiles(runs[3].every), "(2 cameras; the second in a worker thread)")
        if baseline is not None:
            b = runs[-1]
            ratio = statistics.median(new.windowed) / statistics.median(b.windowed)
            row("baseline windowed", percentiles(b.windowed),
                f"(the baseline tree; this tree's median is {ratio:.3f} of it)")
            row("baseline all", percentiles(b.every), f"(the baseline tree, its defaults; {b.whole} whole frames)")


def memory_run(n_ticks: int, n_robots: int) -> None:
    markers = default_markers(n_robots)
    renderer = Renderer(markers, rng=1)
    loop = 100  # frames in one lap of the circle
    radius = 0.3
    speed = 2 * np.pi * radius / (loop * 0.1)
    laps = list(itertools.islice(circle_motion(n_robots, ids=markers.ids, radius=radius, speed=speed), loop))
    rng = np.random.default_rng(1)
    images = [[renderer.render(c, w, Degradations.realistic(), rng).image for c in CAMS] for w in laps]
    tracker = Tracker(CAMS, markers)
    tracemalloc.start()
    peak_100 = 0
    lost = 0
    t0 = time.perf_counter()
    for k in range(n_ticks):
        pair = [Frame(img, k * 0.1, c.name, k) for img, c in zip(images[k % loop], CAMS, strict=True)]
        poses = tracker.process(pair)
        lost += len(poses.lost)
        if k == 99:
            peak_100 = tracemalloc.get_traced_memory()[1]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"memory: {n_robots} robots, {n_ticks} ticks in {time.perf_counter() - t0:.0f} s: "
          f"peak over the first 100 ticks {peak_100 / 2**20:.2f} MB, over all {peak / 2**20:.2f} MB "
          f"(growth {(peak - peak_100) / 2**20:.2f} MB); lost reports {lost}")


def soak(n_ticks: int, n_robots: int) -> None:
    markers = default_markers(n_robots)
    renderer = Renderer(markers, rng=2)
    worlds = random_walk(markers.ids, speed=0.15, min_separation=0.075, rng=2)
    tracker = Tracker(CAMS, markers)
    rng = np.random.default_rng(2)
    swaps = unseen = 0
    pos, head = [], []
    t0 = time.perf_counter()
    for k, w in enumerate(itertools.islice(worlds, n_ticks)):
        rendered = [renderer.render(c, w, Degradations.realistic(), rng) for c in CAMS]
        visible = rendered[0].truth.visible | rendered[1].truth.visible
        poses = tracker.process([Frame(r.image, w.t, c.name, k) for r, c in zip(rendered, CAMS, strict=True)])
        rows = np.searchsorted(w.ids, poses.ids)
        seen = poses.age == 0
        err = np.hypot(*(poses.xy - w.xy[rows]).T)[seen]
        swaps += int(np.count_nonzero(err > 0.01))
        unseen += int(np.count_nonzero(~np.isin(w.ids[visible], poses.ids[seen])))
        pos.append(err)
        head.append(np.abs((poses.theta - w.theta[rows] + np.pi) % (2 * np.pi) - np.pi)[seen])
        if (k + 1) % 1000 == 0 and k + 1 < n_ticks:
            print(f"soak: {k + 1} ticks, identity swaps {swaps}, unreported visible robots {unseen}", flush=True)
    e, h = np.concatenate(pos), np.concatenate(head)
    print(f"soak: {n_robots} robots, {n_ticks} ticks in {time.perf_counter() - t0:.0f} s: identity swaps {swaps}, "
          f"unreported visible robots {unseen}; position RMS {np.sqrt(np.mean(e**2)) * 1e3:.3f} mm, "
          f"p99 {np.percentile(e, 99) * 1e3:.3f} mm, max {e.max() * 1e3:.3f} mm; heading RMS "
          f"{np.degrees(np.sqrt(np.mean(h**2))):.3f} deg")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--repeat", type=int, default=30, help="timing repetitions per stage (default: 30)")
    parser.add_argument("--ticks", type=int, default=40, help="two-camera ticks rendered per fleet (default: 40)")
    parser.add_argument("--rounds", type=int, default=3, help="passes of the tracker over those ticks (default: 3)")
    parser.add_argument("--memory-ticks", type=int, default=0, metavar="N",
                        help="also run N ticks under tracemalloc (the issue's figure: 10000)")
    parser.add_argument("--soak", type=int, default=0, metavar="N", help="also render and track N ticks, counting swaps")
    parser.add_argument("--robots", type=int, default=30, help="robots of the memory run and the soak (default: 30)")
    parser.add_argument("--no-speed", action="store_true", help="skip the speed table (long runs only)")
    parser.add_argument("--cpu", action="store_true", help="time the speed table in process CPU time, not wall time")
    parser.add_argument("--threads", action="store_true", help="also time the ticks with a worker thread per camera")
    parser.add_argument("--baseline", metavar="TREE", help="also time the ticks of the tracker of another source tree")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if args.cpu:
        CLOCK[0] = time.process_time
    if not args.no_speed:
        speed_table(args.repeat, args.ticks, args.rounds, args.threads,
                    baseline_tracker(args.baseline) if args.baseline else None)
    if args.memory_ticks:
        memory_run(args.memory_ticks, args.robots)
    if args.soak:
        soak(args.soak, args.robots)


if __name__ == "__main__":
    main()
