"""A small hand-made run log with every topic, written through the real Recorder (for export tests).

Robots circle the origin; robot ``i`` at tick ``k`` is at angle ``0.1 k + i``, radius 0.3 m, so
every value a test finds in an export can be recomputed here. :func:`robot_xy` states it.
"""

from __future__ import annotations

import base64
import math
from pathlib import Path

import cv2
import numpy as np

from recordings import Recorder, build_manifest
from recordings.schema import detections_topic, image_topic

DT = 0.1
RADIUS = 0.3
BOUNDS = [-1.0, -0.75, 1.0, 0.75]


def robot_xy(i: int, k: int) -> tuple[float, float]:
    a = 0.1 * k + i
    return RADIUS * math.cos(a), RADIUS * math.sin(a)


def jpeg(k: int) -> bytes:
    img = np.full((48, 64, 3), 40 + k % 200, dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def write_run(path: Path, *, ticks: int = 5, robots: int = 3, cameras: tuple[str, ...] = ("cam0",),
              frames: bool = True) -> Path:
    ids = list(range(1, robots + 1))
    manifest = build_manifest("test", software_version="0", config={"steps": ticks, "bounds": BOUNDS},
                              robots=ids, cameras=cameras, start_time="2026-01-01T00:00:00+00:00",
                              command_line=["test"])
    with Recorder(path, manifest=manifest) as rec:
        for k in range(ticks):
            t = DT * k
            xs, ys = zip(*(robot_xy(i, k) for i in ids), strict=True)
            th = [0.1 * k + i + math.pi / 2 for i in ids]
            rec.log("/poses", {"t": t, "ids": ids, "x": list(xs), "y": list(ys), "theta": th,
                               "quality": [0.9 - 0.01 * i for i in ids], "error": [1e-3] * robots,
                               "age": [0.0] * robots, "cameras": [1] * robots, "lost": [],
                               "disagreement": 0.001 * k, "uncovered": []}, tick=k, t=t)
            rec.log("/scene", {"truth": True, "ids": ids, "x": list(xs), "y": list(ys), "theta": th,
                               "obstacles": [{"x": 0.5, "y": 0.2, "z": 0.0, "radius": 0.05, "clearance": 0.1}],
                               "rendezvous": [0.0, 0.4], "bounds": BOUNDS}, tick=k, t=t)
            rec.log("/control/local_views", {"r": 0.5, "ids": ids,
                                             "neighbours": [[j for j in ids if j != i] for i in ids]}, tick=k, t=t)
            rec.log("/control/tasks", {"ids": ids, "tasks": [["lattice", "rendezvous"]] * robots,
                                       "targets": [[-1, -1]] * robots}, tick=k, t=t)
            rec.log("/control/commands", {"ids": ids, "velocity": [[0.01 * i, 0.02 * k] for i in ids],
                                          "kind": "v_omega", "command": [[0.05, 0.1]] * robots,
                                          "wheels": [[5, 7]] * robots, "sent": False}, tick=k, t=t)
            rec.log("/robots/links", {"ids": ids, "replied": [i != 2 for i in ids],
                                      "latency": [None if i == 2 else 0.01 * i + 0.001 * k for i in ids],
                                      "health": ["lost" if i == 2 else "ok" for i in ids]}, tick=k, t=t)
            rec.log("/metrics", {"energy": 0.1 / (k + 1), "energy_normalized": 1.0 / (k + 1), "delta": 0.05 * k,
                                 "edges": 3, "components": 1 + k % 2, "min_distance": 0.2, "closest_pair": [1, 2],
                                 "centroid_to_rendezvous": 0.4}, tick=k, t=t)
            if k == 2:
                rec.log("/events", {"level": "warning", "kind": "lost", "text": "not seen for 0.5 s", "robot": 2},
                        tick=k, t=t)
            for cam in cameras:
                rec.log(detections_topic(cam), {
                    "t": t, "delivering": True, "full_frame": k == 0,
                    "blobs": {"u": [10.0 + k, 20.0], "v": [5.0, 6.0 + k], "colour": [0, 1]},
                    "markers": {"ids": [1], "body_u": [10.0 + k], "body_v": [5.0], "head_u": [20.0],
                                "head_v": [6.0 + k]}}, tick=k, t=t)
                if frames:
                    rec.log(image_topic(cam), {"timestamp": {"sec": int(t), "nsec": int(round((t % 1) * 1e9))},
                                               "frame_id": cam, "format": "jpeg",
                                               "data": base64.b64encode(jpeg(k)).decode()}, tick=k, t=t)
            rec.end_tick(k, t)
    return path
