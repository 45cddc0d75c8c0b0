"""Where a run goes in rerun: entity paths, the world-to-view flip and the default blueprint.

One layout serves the export of a recorded run (:mod:`recordings.rerun_export`) and the live viewer
of a running loop (:mod:`recordings.rerun_live`), so a live run and its replay look the same.

Entities (world frame, metres, radians; image pixels with +v down):

* ``/arena/world``: a static ``Transform3D`` with scale ``(1, -1, 1)`` (see below); below it, in
  world coordinates: ``bounds``, ``obstacles``, ``rendezvous``, ``robots`` (one point per robot,
  labelled with its id), ``headings``, ``ranges`` (the interaction range r around each robot),
  ``edges`` (the lattice: pairs of robots within each other's range), ``trails/<id>``;
* ``/cameras/<name>``: ``image`` (the recorded JPEG), ``blobs``, ``markers`` (the detections) and
  ``projected`` (the fused poses projected through the camera's calibration);
* ``/series/...``: time series: ``flock/energy_per_d2``, ``flock/delta``, ``flock/components``,
  ``speed/<id>``, ``quality/<id>``, ``latency/<id>``, ``tracker/disagreement``;
* ``/events``: a text log.

Timelines: ``tick`` (sequence, the run's tick index) and ``time`` (duration, seconds on the run
clock).

Why the flip. rerun's 2-D views draw +y downwards, as images do; the world frame has +y up (seen
from above, +x right, +y away from the operator). Everything under ``/arena/world`` keeps its true
world coordinates (what a hover or a query shows), and the one static transform from
``/arena/world`` to the view's origin ``/arena`` mirrors y, so a robot at +y is drawn above the
origin and headings turn counter-clockwise on screen. :func:`world_to_view` states the same map.

>>> from recordings.rerun_layout import robot_path, world_to_view
>>> world_to_view([[0.0, 0.5]]).tolist()
[[0.0, -0.5]]
>>> robot_path("series/speed", 3)
'/series/speed/3'
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import rerun.blueprint as rrb

ARENA = "/arena"
WORLD = "/arena/world"
BOUNDS = f"{WORLD}/bounds"
OBSTACLES = f"{WORLD}/obstacles"
RENDEZVOUS = f"{WORLD}/rendezvous"
ROBOTS = f"{WORLD}/robots"
HEADINGS = f"{WORLD}/headings"
RANGES = f"{WORLD}/ranges"
EDGES = f"{WORLD}/edges"
TRAILS = f"{WORLD}/trails"

CAMERAS = "/cameras"
SERIES = "/series"
ENERGY = f"{SERIES}/flock/energy_per_d2"
DELTA = f"{SERIES}/flock/delta"
COMPONENTS = f"{SERIES}/flock/components"
SPEED = f"{SERIES}/speed"
QUALITY = f"{SERIES}/quality"
LATENCY = f"{SERIES}/latency"
DISAGREEMENT = f"{SERIES}/tracker/disagreement"
EVENTS = "/events"

TICK_TIMELINE = "tick"
TIME_TIMELINE = "time"

#: Scale of the static transform from ``/arena/world`` to ``/arena``: mirrors y (see module docstring).
WORLD_TO_VIEW_SCALE = (1.0, -1.0, 1.0)

#: Length of the heading arrows drawn from each robot's centre, m.
HEADING_ARROW_M = 0.05
# Colour of robot id i is PALETTE[i % len(PALETTE)] (Tableau 10): distinct and colour-blind tolerable.
PALETTE = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
     [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
    dtype=np.uint8,
)


def world_to_view(xy: ArrayLike) -> np.ndarray:
    """Where the arena view draws world points ``(N, 2)`` (m): ``(x, -y)`` in rerun's y-down 2-D view."""
    p = np.asarray(xy, dtype=np.float64)
    return p * np.asarray(WORLD_TO_VIEW_SCALE[:2])


def robot_path(prefix: str, robot_id: int) -> str:
    """Entity path of one robot's item under ``prefix`` (``"series/speed"`` -> ``/series/speed/<id>``)."""
    return f"/{prefix.strip('/')}/{int(robot_id)}"


def camera_path(camera: str, item: str) -> str:
    """Entity path of a camera's ``image``, ``blobs``, ``markers`` or ``projected``."""
    return f"{CAMERAS}/{camera}/{item}"


def robot_colours(ids: ArrayLike) -> np.ndarray:
    """``(N, 3) uint8`` colour of each robot id (fixed per id, so a robot keeps its colour)."""
    return PALETTE[np.asarray(ids, dtype=np.int64) % len(PALETTE)]


def blueprint(
    cameras: Sequence[str] = (),
    *,
    bounds: Sequence[float] | None = None,
    events: bool = True,
) -> rrb.Blueprint:
    """The default layout: the arena from above, each camera, the time series and the events.

    Parameters
    ----------
    cameras:
        Camera names, one image view each.
    bounds:
        ``[xmin, ymin, xmax, ymax]`` of the arena (m, world frame); the arena view opens on them.
    events:
        Show the text log of events.
    """
    import rerun.blueprint as rrb

    arena_kw = {}
    if bounds is not None:
        x0, y0, x1, y1 = (float(b) for b in bounds)
        pad = 0.05 * max(x1 - x0, y1 - y0)
        # The view shows (x, -y): the world's y range [y0, y1] is the view's [-y1, -y0].
        arena_kw["visual_bounds"] = rrb.VisualBounds2D(x_range=[x0 - pad, x1 + pad], y_range=[-y1 - pad, -y0 + pad])
    arena = rrb.Spatial2DView(name="arena (world frame, +y up)", origin=ARENA, **arena_kw)
    left: list[rrb.Container | rrb.View] = [arena]
    if events:
        left.append(rrb.TextLogView(name="events", origin=EVENTS))
    plots = [
        rrb.TimeSeriesView(name="E/d^2 and delta", origin=f"{SERIES}/flock", contents=[ENERGY, DELTA]),
        rrb.TimeSeriesView(name="components", origin=COMPONENTS),
        rrb.TimeSeriesView(name="speed (m/s)", origin=SPEED),
        rrb.TimeSeriesView(name="quality", origin=QUALITY),
        rrb.TimeSeriesView(name="link latency (s)", origin=LATENCY),
        rrb.TimeSeriesView(name="camera disagreement (m)", origin=DISAGREEMENT),
    ]
    right: list[rrb.Container | rrb.View] = []
    if cameras:
        right.append(rrb.Tabs(*[rrb.Spatial2DView(name=c, origin=f"{CAMERAS}/{c}") for c in cameras]))
    right.append(rrb.Tabs(*plots))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=[3, 1] if events else None), rrb.Vertical(*right)),
        collapse_panels=False,
    )


def log_world_frame(rec: object, robot_ids: Sequence[int] = ()) -> None:
    """Log the static parts every layout needs: the y flip of ``/arena/world`` and the robots' colours.

    ``rec`` is a ``rerun.RecordingStream``. Each robot id becomes a class id whose label is the id
    and whose colour is :func:`robot_colours`, so points, arrows and series logged with
    ``class_ids=ids`` are coloured per robot.
    """
    import rerun as rr

    rec.log(WORLD, rr.Transform3D(scale=WORLD_TO_VIEW_SCALE), static=True)  # type: ignore[attr-defined]
    ids = [int(i) for i in robot_ids]
    if ids:
        colours = robot_colours(ids)
        rec.log(  # type: ignore[attr-defined]
            "/",
            rr.AnnotationContext([
                rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=str(i), color=tuple(int(v) for v in c)))
                for i, c in zip(ids, colours, strict=True)
            ]),
            static=True,
        )
