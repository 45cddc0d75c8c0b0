"""Cost and size of recording a run: overhead per tick and bytes per tick.

Run: ``.venv/bin/python bench/recordings.py [--ticks 300] [--frame-ticks 6] [--repeat 3]``

State (no frames): for 7 and 30 unicycles (``paper-7``, ``paper-30`` with the lab's noise) it
times the simulated run without recording and, in the same process, with every tick recorded
(all topics of :mod:`recordings.from_sim`) for three writer settings: a chunk closed and handed
to the OS every tick (the default, crash-safe at every tick), every 10 ticks, and every tick
without compression. It prints the wall time per tick of both (best of ``--repeat``), their ratio,
the recording's share in ms per tick, and the bytes per tick of the file.

Frames: for the same fleets it renders the two synthetic cameras (1024 x 768, realistic
degradations) for ``--frame-ticks`` ticks and records them every tick as JPEG (quality 90 and
80), printing bytes per tick with frames and the cost of JPEG encoding plus logging per tick
(the rendering itself is the simulator's, not the recorder's, and is not counted).
"""

from __future__ import annotations

import sys
from pathlib import Path

# This script is named like the package it measures: drop its own folder from the import path.
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from flocklab import scenario as scen  # noqa: E402
from flocklab.recording import SimFrames, sim_context, sim_manifest  # noqa: E402
from recordings import Recorder  # noqa: E402
from recordings.from_sim import record_sim_tick  # noqa: E402
from recordings.images import compressed_image, encode_jpeg  # noqa: E402
from recordings.schema import image_topic  # noqa: E402
from vision.scene import Scene  # noqa: E402

SETTINGS = [("every tick, zstd", 1, "zstd"), ("every 10 ticks, zstd", 10, "zstd"), ("every tick, none", 1, "none")]


def _scenario(name: str, ticks: int) -> scen.Scenario:
    return scen.with_overrides(scen.load(name), steps=ticks, noise=True)


def _time_state(sc: scen.Scenario, folder: Path, flush_every: int | None, compression: str) -> tuple[float, int]:
    """Seconds of the whole run, bytes written (0 without recording)."""
    if flush_every is None:
        start = time.perf_counter()
        scen.simulate_scenario(sc)
        return time.perf_counter() - start, 0
    path = folder / f"run-{sc.agents}-{flush_every}-{compression}.mcap"
    ctx = sim_context(sc)
    start = time.perf_counter()
    with Recorder(path, manifest=sim_manifest(sc, frames=None), overwrite=True, flush_every=flush_every,
                  compression=compression) as rec:
        scen.simulate_scenario(sc, on_tick=lambda tick: record_sim_tick(rec, tick, ctx))
    return time.perf_counter() - start, path.stat().st_size


def _frames(sc: scen.Scenario, folder: Path, quality: int) -> tuple[float, int]:
    """(seconds of JPEG encoding + logging per tick, bytes per tick) with both cameras every tick."""
    frames = SimFrames(sc, 1)
    ticks = []
    scen.simulate_scenario(sc, on_tick=ticks.append)
    rendered = []
    for tick in ticks:
        world_msgs = []
        world = Scene(tick.t, frames.ids, tick.positions, tick.headings)
        for cam in frames.cameras:
            world_msgs.append((cam.name, frames.renderer.render(cam, world, frames.degrade, rng=frames.rng).image))
        rendered.append(world_msgs)
    path = folder / f"frames-{sc.agents}-{quality}.mcap"
    ctx = sim_context(sc)
    spent = 0.0
    with Recorder(path, manifest=sim_manifest(sc, frames=frames), overwrite=True) as rec:
        for tick, images in zip(ticks, rendered, strict=True):
            start = time.perf_counter()
            extra = [(image_topic(name), compressed_image(encode_jpeg(img, quality), stamp=tick.t, frame_id=name))
                     for name, img in images]
            record_sim_tick(rec, tick, ctx, extra)
            spent += time.perf_counter() - start
    return spent / len(ticks), path.stat().st_size // len(ticks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--frame-ticks", type=int, default=6)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        print(f"state only, {args.ticks} ticks, best of {args.repeat}")
        print(f"{'robots':>6}  {'chunk flushed':<22}{'sim ms/tick':>12}{'recorded ms/tick':>18}{'ratio':>7}"
              f"{'rec ms/tick':>12}{'bytes/tick':>12}")
        for name in ("paper-7", "paper-30"):
            sc = _scenario(name, args.ticks)
            base = min(_time_state(sc, folder, None, "zstd")[0] for _ in range(args.repeat))
            for label, every, comp in SETTINGS:
                runs = [_time_state(sc, folder, every, comp) for _ in range(args.repeat)]
                wall, size = min(r[0] for r in runs), runs[0][1]
                print(f"{sc.agents:>6}  {label:<22}{base / args.ticks * 1e3:>12.3f}{wall / args.ticks * 1e3:>18.3f}"
                      f"{wall / base:>7.2f}{(wall - base) / args.ticks * 1e3:>12.3f}{size / args.ticks:>12.0f}")
        print(f"\nwith both cameras' frames every tick (1024 x 768), {args.frame_ticks} ticks")
        print(f"{'robots':>6}  {'JPEG quality':>12}{'encode+log ms/tick':>20}{'bytes/tick':>12}")
        for name in ("paper-7", "paper-30"):
            sc = _scenario(name, args.frame_ticks)
            for quality in (90, 80):
                cost, size = _frames(sc, folder, quality)
                print(f"{sc.agents:>6}  {quality:>12}{cost * 1e3:>20.2f}{size:>12.0f}")


if __name__ == "__main__":
    main()
