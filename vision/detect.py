"""Colour-blob detection: every marker disc of a frame in one pass, with sub-pixel centroids.

Pixel convention (as everywhere in :mod:`vision` and :mod:`calibration`): OpenCV's, ``(u, v)``
with u to the right and v down, the centre of the top-left pixel at (0, 0). Images are BGR uint8;
hue is OpenCV's 8-bit hue (0..180, two degrees per unit) internally and degrees (0..360) in the
results.

The cost does not grow with the number of colours: there is one "any marker colour" mask, not one
pass per colour.

White balance: every function takes optional ``gains`` (b, g, r), applied to the pixels before
they are converted to HSV (:mod:`calibration.white_balance`; the tracker estimates them from the
robots' neutral tops), so a drifting camera white balance moves no hue.

0. **Mask** (:func:`colour_mask`): a pixel is "marker coloured" when it is saturated and bright
   enough to be any marker colour (the lowest thresholds of the colour classes, one ``inRange``)
   and its chroma (HSV saturation times value: max - min of BGR) reaches ``chroma_min``: on a dark
   top the saturation of a grey pixel is mostly noise, its chroma is not. A pixel whose 3x3 neighbourhood of marker-coloured pixels spans more than ``split_hue_deg`` of
   hue is dropped: the two discs of a marker differ in colour (the default classes by 60
   degrees), so they stay apart however narrow the gap between them is and whatever the top under
   them (a dark top mixed into a disc's edge keeps its hue), while a disc whose hue is shifted by
   a tint or blurred into its neighbour stays whole.
1. **Find** (skipped when the caller gives target positions, e.g. the tracker's predictions): the
   frame downscaled ``downscale`` times (area averaging; 1, full resolution, keeps a 1 px gap
   between the discs), converted to HSV once, thresholded (saturated and bright enough); the
   hue split of step 0 then runs only on the regions around that threshold's components
   (merged until disjoint, gathered into one mosaic), which gives the mask of the whole frame
   at a fraction of its cost; one ``findContours`` (outer boundaries, also those inside another
   blob's holes: a disc on a robot's top amid a saturated floor); bounding boxes of all contours at once
   (``reduceat``). Blobs touching the image border are dropped (a disc cut by the
   border has a biased centroid). :func:`search_candidates` is a cheaper, coarser look (any blob
   of marker colour on a frame downscaled several times) for blobs nothing explains.
2. **Refine**: a ``patch_px`` square of the full-resolution frame around each candidate is
   gathered into one wide mosaic (a strided view, one copy), converted to HSV once and labelled once (``connectedComponents``);
   :func:`refine_frames` puts the patches of several frames (the tracker's cameras) in one mosaic.
   In each patch the component under the target (else the one nearest it) is kept, unless it
   touches the patch's border (a cut-off disc, or a blob too large for a marker). Its centroid
   is intensity-weighted within its mask dilated by one pixel: the weight of a pixel is its
   chroma (max - min of BGR, which a matte disc on a grey floor mixes linearly with its coverage
   of the pixel) minus the floor's chroma, so anti-aliased edge pixels count by their coverage.
   Keeping the weights inside the blob matters: a centroid weighted over a large noisy window
   lands several times further off (tenths of a pixel against hundredths). All moments are sums over the mosaic's
   patches at once (numpy reductions), no per-blob Python loop.
3. **Classify** each blob by the mean hue (on the circle), saturation and value of its pixels in
   a 5x5 window at its centroid, against the colour classes (nearest hue centre within its
   tolerance; saturation and value at least 0.6 times the class's minima, since a small disc
   blurred into its neutral top keeps its hue but not its saturation).

Shape figures for the identification stage: ``roundness`` (square root of the ratio of the
blob's second-moment eigenvalues: 1 for a disc seen head-on) and ``fill`` (the weighted area over
the area of the ellipse with the same weighted second moments: 1 for a filled disc, less for a
ring or a ragged blob).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.colours import ColourClass
from calibration.white_balance import gains_lut
from vision.errors import VisionError


@dataclass(frozen=True)
class DetectConfig:
    """Detection settings (pixels of the full-resolution frame unless stated).

    Attributes
    ----------
    sat_min, val_min:
        HSV saturation and value (0..1) a pixel needs to count as "some marker colour"; None
        (the default) takes the lowest thresholds of the colour classes, the saturation's times
        0.6 (a small disc blurred into a light top loses saturation at its edges, and a blob is
        classified by its centre against the classes' own thresholds anyway).
    chroma_min:
        Chroma (max - min of BGR, 0..1 of 255) a pixel needs to count as "some marker colour"
        (after the white balance): above the sensor noise of a dark top, below a disc's
        blurred edge.
    floor_chroma:
        Chroma (0..1 of 255) of the floor, subtracted from the weights of the centroid.
    split_hue_deg:
        Largest hue range (degrees) of a mask pixel's 3x3 neighbourhood (see step 0).
    downscale:
        Downscaling factor of the find pass (1 = full resolution: needed where the gap between a
        marker's discs is under about 2 px at full resolution).
    patch_px:
        Side of the refine patch (8 to 255): must hold the largest disc plus the targets'
        uncertainty.
    min_area_px, max_area_px:
        Range of blob areas kept (full-resolution pixels).
    """

    sat_min: float | None = None
    val_min: float | None = None
    chroma_min: float = 0.12
    floor_chroma: float = 0.08
    split_hue_deg: float = 16.0
    downscale: int = 2
    patch_px: int = 32
    min_area_px: float = 12.0
    max_area_px: float = 4000.0

    def __post_init__(self) -> None:
        for name in ("sat_min", "val_min", "chroma_min", "floor_chroma"):
            value = getattr(self, name)
            if value is None and name in ("sat_min", "val_min"):
                continue
            if not 0 <= value < 1:
                raise VisionError(f"detect config: {name} must lie in [0, 1), got {value!r}")
        if not 0 < self.split_hue_deg < 180:
            raise VisionError(f"detect config: split_hue_deg must lie in (0, 180), got {self.split_hue_deg!r}")
        if not isinstance(self.downscale, int) or self.downscale < 1:
            raise VisionError(f"detect config: downscale must be an integer >= 1, got {self.downscale!r}")
        if not isinstance(self.patch_px, int) or not 8 <= self.patch_px <= 255:
            raise VisionError(f"detect config: patch_px must be an integer in [8, 255], got {self.patch_px!r}")
        if not 0 < self.min_area_px < self.max_area_px:
            raise VisionError("detect config: need 0 < min_area_px < max_area_px")


@dataclass(frozen=True)
class Blobs:
    """Colour blobs of one frame (all arrays have one row per blob).

    Attributes
    ----------
    uv:
        ``(N, 2)`` sub-pixel centroids (pixels, OpenCV's convention).
    area:
        ``(N,)`` chroma-weighted areas (pixels): the blob's summed centroid weights over the
        weight of its interior (its largest 3x3 mean weight), i.e. the area the disc covers, edge
        pixels by their coverage.
    colour:
        ``(N,) int64`` index into ``colour_names`` of each blob's colour class, -1 for none.
    hue_deg:
        ``(N,)`` chroma-weighted circular mean hue (degrees, 0..360).
    sat, val:
        ``(N,)`` chroma-weighted mean saturation and value (0..1).
    roundness, fill:
        ``(N,)`` shape figures (see the module docstring).
    colour_names:
        Names of the colour classes, in the order ``colour`` indexes.
    """

    uv: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    area: np.ndarray = field(default_factory=lambda: np.empty(0))
    colour: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    hue_deg: np.ndarray = field(default_factory=lambda: np.empty(0))
    sat: np.ndarray = field(default_factory=lambda: np.empty(0))
    val: np.ndarray = field(default_factory=lambda: np.empty(0))
    roundness: np.ndarray = field(default_factory=lambda: np.empty(0))
    fill: np.ndarray = field(default_factory=lambda: np.empty(0))
    colour_names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    def take(self, rows: np.ndarray) -> Blobs:
        """The blobs at ``rows`` (an index or boolean array)."""
        return Blobs(
            self.uv[rows],
            self.area[rows],
            self.colour[rows],
            self.hue_deg[rows],
            self.sat[rows],
            self.val[rows],
            self.roundness[rows],
            self.fill[rows],
            self.colour_names,
        )

    def merged(self, other: Blobs) -> Blobs:
        """These blobs and those of ``other`` (of the same frame) not within 1 px of one of them."""
        if len(other) == 0:
            return self
        if len(self):
            d2 = np.square(other.uv[:, None, :] - self.uv[None, :, :]).sum(axis=2)
            other = other.take(d2.min(axis=1) >= 1.0)
        return Blobs(
            *(np.concatenate([a, b]) for a, b in zip(self._arrays(), other._arrays(), strict=True)),
            colour_names=self.colour_names or other.colour_names,
        )

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.uv, self.area, self.colour, self.hue_deg, self.sat, self.val, self.roundness, self.fill)


_KERNEL_3X3 = np.ones((3, 3), np.uint8)
#: The mask's default saturation threshold over the lowest of the colour classes.
_MASK_SAT_FACTOR = 0.6
#: 8-bit hue turned by half a turn (90 units), so that red's hues lie together.
_HUE_HALF_TURN = ((np.arange(256) + 90) % 180).astype(np.uint8)
# Offsets (row, column) of a 5x5 window.
_OFF5 = np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3), indexing="ij"), axis=-1).reshape(-1, 2)


@functools.lru_cache(maxsize=8)
def _window5(width: int) -> np.ndarray:
    """``(25,)`` flat offsets of a 5x5 window's pixels (row by row) in an image ``width`` pixels wide."""
    at = _OFF5[:, 0] * width + _OFF5[:, 1]
    at.flags.writeable = False
    return at


def _clamp(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``a`` limited to ``[lo, hi]`` (``np.clip`` costs more on small arrays)."""
    return np.minimum(np.maximum(a, lo), hi)


def _any_colour_low(config: DetectConfig, table: ColourTable) -> tuple[int, int, int]:
    """Lower HSV bound of the "any marker colour" mask (8-bit HSV)."""
    sat = _MASK_SAT_FACTOR * float(table.sat_min.min()) if config.sat_min is None else config.sat_min
    val = float(table.val_min.min()) if config.val_min is None else config.val_min
    return (0, int(np.ceil(sat * 255)), int(np.ceil(val * 255)))


#: Every 8-bit level at many offsets (a vector loop's body and its tail), in each channel.
_LEVELS = (np.arange(256 * 17 + 7) % 256).astype(np.uint8)[None, :, None].repeat(3, axis=2)


@functools.lru_cache(maxsize=16)
def _gain_op(gains: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray | None]:
    """The lookup table of white-balance ``gains``, and their diagonal matrix for ``cv2.transform``.

    ``cv2.transform`` costs a third of a three-channel ``cv2.LUT``, but rounds a level now and
    then the other way: the matrix is given only when it maps every level to the same bytes.
    """
    lut = gains_lut(np.array(gains))
    matrix = np.diag(gains)
    return lut, matrix if np.array_equal(cv2.transform(_LEVELS, matrix), cv2.LUT(_LEVELS, lut)) else None


def _balanced(image: np.ndarray, gains: np.ndarray | None, *, out: np.ndarray | None = None) -> np.ndarray:
    """``image`` with the white-balance ``gains`` (b, g, r) applied (itself when None), into
    ``out`` when given (which may be ``image`` itself)."""
    if gains is None:
        return image
    lut, matrix = _gain_op(tuple(float(g) for g in np.asarray(gains).reshape(3)))
    return cv2.LUT(image, lut, dst=out) if matrix is None else cv2.transform(image, matrix, dst=out)


def colour_mask(
    hsv: np.ndarray, table: ColourTable, config: DetectConfig, *, chroma8: np.ndarray | None = None
) -> np.ndarray:
    """``(H, W) uint8`` mask (255 = marker coloured) of an 8-bit HSV image (see step 0 above).

    Parameters
    ----------
    hsv:
        ``(H, W, 3)`` uint8 HSV (OpenCV's: hue 0..180).
    table, config:
        The colour classes and the detection settings (lowest saturation and value).
    chroma8:
        The chroma of ``hsv`` (saturation times value over 255) when the caller has it already.
    """
    return _mask_and_chroma(hsv, table, config, chroma8)[0]


def _bright_and_coloured(
    hsv: np.ndarray, table: ColourTable, config: DetectConfig, chroma8: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The mask of the pixels saturated, bright and chromatic enough for a marker colour (before
    the hue split), and the chroma (saturation times value over 255) of ``hsv``."""
    # Two extracted channels and single-channel thresholds cost less than a three-channel
    # inRange (whose hue bounds take every hue) beside the extractions the chroma needs anyway.
    # In place from here on: fewer buffers, so fewer cache lines a pass over a cold frame touches.
    _, sat_lo, val_lo = _any_colour_low(config, table)
    sat, val = cv2.extractChannel(hsv, 1), cv2.extractChannel(hsv, 2)
    chroma = cv2.multiply(sat, val, scale=1.0 / 255.0) if chroma8 is None else chroma8
    cv2.threshold(sat, sat_lo - 1, 255, cv2.THRESH_BINARY, dst=sat)
    cv2.threshold(val, val_lo - 1, 255, cv2.THRESH_BINARY, dst=val)
    mask = cv2.bitwise_and(sat, val, dst=sat)
    return cv2.bitwise_and(mask, cv2.compare(chroma, config.chroma_min * 255.0, cv2.CMP_GE, dst=val), dst=mask), chroma


def _mask_and_chroma(
    hsv: np.ndarray, table: ColourTable, config: DetectConfig, chroma8: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`colour_mask` of ``hsv`` and its chroma (``(H, W) uint8`` each)."""
    mask, chroma = _bright_and_coloured(hsv, table, config, chroma8)
    unmasked = cv2.bitwise_not(mask)
    hue = cv2.extractChannel(hsv, 0)
    work, top, bottom = np.empty_like(hue), np.empty_like(hue), np.empty_like(hue)
    spread = None
    for turn in (False, True):
        if turn:  # the second look sees red's hues without the wrap
            cv2.LUT(hue, _HUE_HALF_TURN, dst=hue)
        cv2.dilate(cv2.bitwise_and(hue, mask, dst=work), _KERNEL_3X3, dst=top)
        cv2.erode(cv2.bitwise_or(hue, unmasked, dst=work), _KERNEL_3X3, dst=bottom)
        if spread is None:
            spread = cv2.subtract(top, bottom)
        else:
            cv2.min(spread, cv2.subtract(top, bottom, dst=top), dst=spread)
    assert spread is not None
    cv2.compare(spread, config.split_hue_deg / 2.0, cv2.CMP_LE, dst=spread)
    return cv2.bitwise_and(mask, spread, dst=mask), chroma


class ColourTable:
    """Colour classes as arrays, for classifying many blobs at once.

    Parameters
    ----------
    colours:
        Colour classes by name (:class:`calibration.colours.ColourClass`).
    """

    def __init__(self, colours: Mapping[str, ColourClass]) -> None:
        if not colours:
            raise VisionError("detect: no colour classes given")
        self.names = tuple(colours)
        cls = list(colours.values())
        self.hue = np.array([c.hue_deg for c in cls], dtype=np.float64) % 360.0
        self.tol = np.array([c.hue_tol_deg for c in cls], dtype=np.float64)
        self.sat_min = np.array([c.sat_min for c in cls], dtype=np.float64)
        self.val_min = np.array([c.val_min for c in cls], dtype=np.float64)
        self.sat_max = np.array([c.sat_max for c in cls], dtype=np.float64)
        self.val_max = np.array([c.val_max for c in cls], dtype=np.float64)

    def classify(
        self, hue_deg: np.ndarray, sat: np.ndarray, val: np.ndarray, *, blend: float = 1.0
    ) -> np.ndarray:
        """``(N,) int64`` class index of each (hue degrees, saturation 0..1, value 0..1); -1 for none.

        The nearest hue centre among the classes whose tolerance, saturation and value ranges
        accept the blob; ``blend`` (0..1) scales the lower saturation and value bounds down, for
        blobs measured as a blend of a disc and the neutral top around it (the same hue, less
        saturated).
        """
        hue_deg = np.asarray(hue_deg, dtype=np.float64).reshape(-1)
        if hue_deg.size == 0:
            return np.empty(0, dtype=np.int64)
        d = np.abs((hue_deg[:, None] - self.hue[None, :] + 180.0) % 360.0 - 180.0)
        ok = (
            (d <= self.tol[None, :])
            & (sat[:, None] >= blend * self.sat_min[None, :])
            & (sat[:, None] <= self.sat_max[None, :])
            & (val[:, None] >= blend * self.val_min[None, :])
            & (val[:, None] <= self.val_max[None, :])
        )
        d = np.where(ok, d, np.inf)
        best = np.argmin(d, axis=1)
        return np.where(ok.any(axis=1), best, -1).astype(np.int64)


def _contour_boxes(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding boxes of the outer contours of ``mask``: ``(lo, hi)``, ``(K, 2)`` inclusive (x, y) corners.

    Outer contours at every level: a blob inside another blob's hole (a disc on a robot's top, the
    top a hole in a saturated floor's blob, a wooden table) has its own box.
    """
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if contours:
        contours = [c for c, parent in zip(contours, hierarchy[0, :, 3], strict=True) if parent < 0]
    if not contours:
        return np.empty((0, 2), np.int64), np.empty((0, 2), np.int64)
    lengths = np.fromiter((len(c) for c in contours), dtype=np.int64, count=len(contours))
    points = np.concatenate(contours).reshape(-1, 2)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return np.minimum.reduceat(points, starts, axis=0), np.maximum.reduceat(points, starts, axis=0)


def _disjoint_regions(lo: np.ndarray, hi: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``(R, 4)`` disjoint boxes ``(x0, y0, x1, y1)`` (end exclusive) covering the given boxes with a 1 px rim.

    Boxes whose rims overlap are merged until none do, so every 8-connected component of the
    mask the boxes came from lies whole inside one region, with its 3x3 neighbourhood.
    """
    h, w = shape
    box = np.column_stack([np.maximum(lo - 1, 0), np.minimum(hi + 2, [w, h])])
    while box.shape[0] > 1:
        over = (
            (box[:, None, 0] < box[None, :, 2]) & (box[None, :, 0] < box[:, None, 2])
            & (box[:, None, 1] < box[None, :, 3]) & (box[None, :, 1] < box[:, None, 3])
        )
        if np.count_nonzero(over) == box.shape[0]:
            break
        # Each box takes the smallest index of the boxes it overlaps; groups merge as the loop repeats.
        group = np.argmax(over, axis=1)
        order = np.argsort(group, kind="stable")
        g = group[order]
        starts = np.flatnonzero(np.concatenate([[True], g[1:] != g[:-1]]))
        merged = box[order]
        box = np.column_stack([
            np.minimum.reduceat(merged[:, :2], starts, axis=0),
            np.maximum.reduceat(merged[:, 2:], starts, axis=0),
        ])
    return box


def _gather(image: np.ndarray, regions: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``regions`` of ``image`` packed on shelves into one zero-filled mosaic.

    Regions are kept one zero pixel apart (a zero pixel is no marker colour, so the mosaic's
    mask in each region equals the frame's). Returns the mosaic and ``(R, 2)`` the (x, y) of each
    region's top-left corner in it.
    """
    sizes = regions[:, 2:] - regions[:, :2]
    order = np.argsort(-sizes[:, 1], kind="stable")
    at = np.zeros((regions.shape[0], 2), np.int64)
    x = y = shelf = 0
    for r in order.tolist():
        rw, rh = int(sizes[r, 0]), int(sizes[r, 1])
        if x and x + rw > width:
            x, y = 0, y + shelf + 1
            shelf = 0
        at[r] = (x, y)
        x += rw + 1
        shelf = max(shelf, rh)
    mosaic = np.zeros((y + shelf, max(width, int(sizes[:, 0].max())), image.shape[2]), image.dtype)
    for r in order.tolist():
        x0, y0, x1, y1 = regions[r].tolist()
        mx, my = at[r].tolist()
        mosaic[my : my + y1 - y0, mx : mx + x1 - x0] = image[y0:y1, x0:x1]
    return mosaic, at


#: A find-pass blob's bounding box needs this fraction of ``min_area_px``: the mask of a small disc
#: in dim light covers its core only, and the refine pass measures its area by chroma anyway.
_FIND_MIN_BOX = 0.25


def find_candidates(
    image: np.ndarray,
    table: ColourTable,
    config: DetectConfig,
    gains: np.ndarray | None = None,
    *,
    regions: np.ndarray | None = None,
) -> np.ndarray:
    """Positions of the "any marker colour" blobs of a frame (the find pass).

    Parameters
    ----------
    image:
        ``(H, W, 3)`` BGR uint8 frame.
    table:
        The colour classes (their lowest saturation and value make the "any colour" mask).
    config:
        Detection settings.
    regions:
        ``(R, 4)`` boxes ``(x0, y0, x1, y1)`` (pixels, end exclusive) to search instead of the
        whole frame: they are merged where they overlap and gathered into one mosaic, which is
        searched as a frame. A blob cut by a region's edge gives a candidate inside its visible
        part (the refine pass measures the whole blob); regions must hold what is sought whole.

    Returns
    -------
    ``(K, 2)`` centres of the blobs' bounding boxes (full-resolution pixels), for the blobs whose
    box is neither too small nor too large for a marker disc and does not touch the image border.
    """
    if regions is not None:
        return _find_in_regions(image, table, config, gains, np.asarray(regions, np.int64).reshape(-1, 4))
    s = config.downscale
    h, w = image.shape[:2]
    small = image if s == 1 else cv2.resize(image, (w // s, h // s), interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(_balanced(small, gains), cv2.COLOR_BGR2HSV)
    # The hue split only ever removes pixels of the saturated-and-bright mask, and looks at a
    # pixel's 3x3 neighbourhood: it runs on the regions around that mask's components only.
    lo, hi = _contour_boxes(cv2.inRange(hsv, _any_colour_low(config, table), (180, 255, 255)))
    big = np.prod((hi - lo + 1) * s, axis=1) >= _FIND_MIN_BOX * config.min_area_px  # a part is never larger
    if not big.any():
        return np.empty((0, 2))
    regions = _disjoint_regions(lo[big], hi[big], hsv.shape[:2])
    mosaic, at = _gather(hsv, regions, hsv.shape[1])
    lo, hi = _contour_boxes(colour_mask(mosaic, table, config))
    if lo.shape[0] == 0:
        return np.empty((0, 2))
    # Back to the frame: the region each box lies in (regions are disjoint in the mosaic).
    size_r = regions[:, 2:] - regions[:, :2]
    within = np.all((lo[:, None, :] >= at[None, :, :]) & (lo[:, None, :] < at[None, :, :] + size_r[None, :, :]), axis=2)
    shift = (regions[:, :2] - at)[np.argmax(within, axis=1)]
    lo, hi = lo + shift, hi + shift
    size = (hi - lo + 1) * s
    sh, sw = hsv.shape[:2]
    inside = (lo[:, 0] > 0) & (lo[:, 1] > 0) & (hi[:, 0] < sw - 1) & (hi[:, 1] < sh - 1)
    box_area = size[:, 0] * size[:, 1]
    max_side = config.patch_px - 2
    keep = (
        inside
        & (box_area >= _FIND_MIN_BOX * config.min_area_px)
        & (size.max(axis=1) <= max_side)
    )
    centre = (lo[keep] + hi[keep]) / 2.0
    # Centre of a downscaled pixel i covers full-resolution pixels s*i .. s*i + s - 1.
    return centre * s + (s - 1) / 2.0


def _find_in_regions(
    image: np.ndarray, table: ColourTable, config: DetectConfig, gains: np.ndarray | None, regions: np.ndarray
) -> np.ndarray:
    """:func:`find_candidates` in the ``regions`` of ``image`` only (see its ``regions``)."""
    h, w = image.shape[:2]
    lo = np.maximum(regions[:, :2], 0)
    hi = np.minimum(regions[:, 2:], [w, h])
    ok = np.all(hi > lo, axis=1)
    if not ok.any():
        return np.empty((0, 2))
    # Inclusive corners one pixel in from the ends: _disjoint_regions adds that pixel back.
    boxes = _disjoint_regions(lo[ok] + 1, hi[ok] - 2, (h, w))
    mosaic, at = _gather(image, boxes, int(np.sqrt(np.prod(boxes[:, 2:] - boxes[:, :2], axis=1).sum())) + 1)
    cand = find_candidates(mosaic, table, config, gains)
    if cand.shape[0] == 0:
        return cand
    size = boxes[:, 2:] - boxes[:, :2]
    px = np.floor(cand)[:, None, :]
    within = np.all((px >= at[None, :, :]) & (px < at[None, :, :] + size[None, :, :]), axis=2)
    found = within.any(axis=1)  # (a candidate always lies in a region: zero pixels between them)
    shift = (boxes[:, :2] - at)[np.argmax(within, axis=1)]
    return (cand + shift)[found]


#: Fewest pixels in the bounding box of a blob of the coarse search.
_SEARCH_MIN_AREA = 2


def search_candidates(
    image: np.ndarray, table: ColourTable, config: DetectConfig, downscale: int, gains: np.ndarray | None = None
) -> np.ndarray:
    """Centres (full-resolution pixels) of the marker-coloured blobs of a coarsely downscaled frame.

    A cheap look over the whole frame for blobs that nothing tracked explains (a robot lost or
    new): one pixel of every ``downscale`` x ``downscale`` block (the one at or after its centre:
    ``cv2.INTER_NEAREST_EXACT``, which reads only every ``downscale``-th row of the frame),
    white-balanced, converted to HSV, thresholded as the mask of step 0 is before its hue split,
    one ``findContours``. Blobs of a single pixel (noise more often than a disc) and blobs
    touching the border of the downscaled frame are dropped. Merged discs and imprecise centres
    do not matter here: a blob only says where to look closer.

    Returns
    -------
    ``(K, 2)`` centres of the blobs' bounding boxes, full-resolution pixels.
    """
    return search_frames([image], table, config, downscale, [gains])[0]


def search_frames(
    images: Sequence[np.ndarray],
    table: ColourTable,
    config: DetectConfig,
    downscale: int,
    gains: Sequence[np.ndarray | None],
) -> list[np.ndarray]:
    """:func:`search_candidates` of several frames (e.g. one per camera) at once: their
    downscaled frames are stacked (a zero row between them) and searched as one, so the fixed
    cost is paid once (the same centres as one search per frame, in the same order).

    Returns
    -------
    One ``(K, 2)`` array of centres (full-resolution pixels) per frame.
    """
    if not images:
        return []
    s = int(downscale)
    sizes = [(img.shape[1] // s, img.shape[0] // s) for img in images]
    rows = [0]  # first row of each frame in the stack, and one past the end
    for _, sh in sizes:
        rows.append(rows[-1] + sh + 1)
    width = max(sw for sw, _ in sizes)
    stack = np.empty((rows[-1] - 1, width, 3), np.uint8)
    for image, (sw, sh), y0, g in zip(images, sizes, rows[:-1], gains, strict=True):
        band = stack[y0 : y0 + sh, :sw]
        cv2.resize(image, (sw, sh), dst=band, interpolation=cv2.INTER_NEAREST_EXACT)
        if g is not None:
            _balanced(band, g, out=band)
        stack[y0 + sh : y0 + sh + 1] = 0  # the zero row after the frame
        if sw < width:
            stack[y0 : y0 + sh, sw:] = 0
    top = np.array(rows)
    hsv = cv2.cvtColor(stack, cv2.COLOR_BGR2HSV, dst=stack)
    mask = _bright_and_coloured(hsv, table, config)[0]
    lo, hi = _contour_boxes(mask)
    frame = np.searchsorted(top, lo[:, 1], side="right") - 1  # the frame of each box (zero rows between)
    y0 = top[frame]
    sw = np.array([w for w, _ in sizes])[frame]
    sh = np.array([h for _, h in sizes])[frame]
    inside = (lo[:, 0] > 0) & (lo[:, 1] > y0) & (hi[:, 0] < sw - 1) & (hi[:, 1] < y0 + sh - 1)
    keep = inside & (np.prod(hi - lo + 1, axis=1) >= _SEARCH_MIN_AREA)
    lo[:, 1] -= y0
    hi[:, 1] -= y0
    centre = (lo + hi) / 2.0 * s + s // 2  # pixel i of the small frame is s i + s // 2
    return [centre[keep & (frame == f)] for f in range(len(images))]


@functools.lru_cache(maxsize=4)
def _column_basis(p: int) -> np.ndarray:
    """``(2, p) float32`` rows 1 and y over the rows y of a patch (for its column sums)."""
    basis = np.vstack([np.ones(p, np.float32), np.arange(p, dtype=np.float32)])
    basis.flags.writeable = False
    return basis


@functools.lru_cache(maxsize=4)
def _moment_basis(p: int) -> np.ndarray:
    """``(p, 3) int64`` columns 1, i, i^2 over the positions i of a patch's rows or columns."""
    grid = np.arange(p, dtype=np.int64)
    basis = np.column_stack([np.ones(p, np.int64), grid, grid * grid])
    basis.flags.writeable = False
    return basis


def refine(
    image: np.ndarray, targets: np.ndarray, table: ColourTable, config: DetectConfig, gains: np.ndarray | None = None
) -> Blobs:
    """Sub-pixel blobs at target positions (the refine and classify passes).

    Parameters
    ----------
    image:
        ``(H, W, 3)`` BGR uint8 frame.
    targets:
        ``(K, 2)`` pixel positions to look at (candidates of :func:`find_candidates`, or
        predicted disc positions).
    table:
        The colour classes.
    config:
        Detection settings.

    Returns
    -------
    The :class:`Blobs` found, at most one per target, duplicates (one blob found from two
    targets) removed.
    """
    return refine_frames([image], [targets], table, config, [gains])[0]


def _nearest_components(sub: np.ndarray, local: np.ndarray, border: np.ndarray, fragment: float) -> np.ndarray:
    """The label of the component nearest each target in its patch (-1 where there is none).

    ``sub``: ``(p, M, p)`` the labels of M patches (row, patch, column); ``local``: ``(M, 2)``
    the targets' (u, v) in their patches; ``border``: which labels touch a patch's border (never
    taken, nor fragments of fewer than ``fragment`` pixels). Nearest by the distance from the
    target to the component's nearest pixel, the first in raster order among equals.
    """
    m, p = sub.shape[1], sub.shape[0]
    at = np.arange(m)
    # (patch, x or y, pixel): squared distances from each target to the patch's columns and rows
    d = np.square(np.arange(p, dtype=np.float32)[None, None, :] - local.astype(np.float32)[:, :, None])
    # (Components never cross patches: the sizes within these patches are their sizes.)
    skip = border | (np.bincount(sub.ravel(), minlength=border.size) < fragment)
    sub_t = sub.transpose(1, 0, 2)  # (patch, row, column)
    d2 = np.where(skip[sub_t], np.inf, d[:, 1, :, None] + d[:, 0, None, :]).reshape(m, -1)
    nearest = np.argmin(d2, axis=1)
    r, c = np.divmod(nearest, p)
    return np.where(np.isfinite(d2[at, nearest]), sub_t[at, r, c], -1)


def refine_frames(
    images: Sequence[np.ndarray],
    targets: Sequence[np.ndarray],
    table: ColourTable,
    config: DetectConfig,
    gains: Sequence[np.ndarray | None],
) -> list[Blobs]:
    """:func:`refine` of several frames (e.g. one per camera) at once: their patches share one
    mosaic, so the fixed cost of the pass is paid once (the same blobs as one :func:`refine` per
    frame, bit for bit).

    Parameters
    ----------
    images, targets, gains:
        One ``(H, W, 3)`` BGR uint8 frame, its ``(K, 2)`` pixel targets and its white-balance
        gains (or None) per frame.
    table, config:
        The colour classes and the detection settings.

    Returns
    -------
    One :class:`Blobs` per frame, in the order of ``images``.
    """
    p = config.patch_px
    out = [Blobs(colour_names=table.names) for _ in images]  # (empty until measured)
    parts = []
    for f, (image, t) in enumerate(zip(images, targets, strict=True)):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise VisionError(f"refine: expected (H, W, 3) uint8 BGR images, got {image.shape} {image.dtype}")
        t = np.asarray(t, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(t).all():
            t = t[np.all(np.isfinite(t), axis=1)]
        h, w = image.shape[:2]
        if t.shape[0] and h >= p and w >= p:
            parts.append((f, image, t))
    if not parts:
        return out
    k = sum(t.shape[0] for _, _, t in parts)
    # The patches side by side in one wide mosaic (OpenCV's cost is per row: keep rows long).
    # One slice copy per patch costs less than any strided gather of them all.
    patches = np.empty((p, k, p, 3), np.uint8)
    origin = np.empty((k, 2), np.int64)  # (x, y) of each patch's top-left pixel in its frame
    frame_of = np.empty(k, np.int64)
    start = 0
    for f, image, t in parts:
        h, w = image.shape[:2]
        end = start + t.shape[0]
        o = np.minimum(np.maximum(np.rint(t).astype(np.int64) - p // 2, 0), (w - p, h - p))
        origin[start:end] = o
        frame_of[start:end] = f
        for i, (x, y) in enumerate(o.tolist(), start):
            patches[:, i] = image[y : y + p, x : x + p]
        if gains[f] is not None:
            part = patches[:, start:end].reshape(p, (end - start) * p, 3)
            _balanced(part, gains[f], out=part)
        start = end
    targets_all = np.concatenate([t for _, _, t in parts])
    mosaic = patches.reshape(p, k * p, 3)
    hsv = cv2.cvtColor(mosaic, cv2.COLOR_BGR2HSV, dst=mosaic)  # in place: one buffer fewer
    mask, chroma8 = _mask_and_chroma(hsv, table, config)
    mask.reshape(p, k, p)[:, :, 0] = 0  # keeps the patches apart in the mosaic
    # 16-bit labels (cheaper to compare) when there cannot be 65 535 components: at most one
    # per 2x2 pixels with 8-connectivity.
    few = (p + 1) * (k * p + 1) // 4 < 65535
    n, labels = cv2.connectedComponents(mask, None, 8, cv2.CV_16U if few else cv2.CV_32S)
    if n <= 1:
        return out
    lab3 = labels.reshape(p, k, p)  # (row, patch, column) view of the wide mosaic
    flat = labels.reshape(-1)
    border = np.zeros(n, dtype=bool)
    for edge in (lab3[0], lab3[-1], lab3[:, :, 1], lab3[:, :, -1]):
        border[edge] = True
    border[0] = True

    # In each patch, the component under the target, else the one with the labelled pixel
    # nearest the target (outside the components that touch the patch's border).
    ar = np.arange(k)
    local = targets_all - origin  # (u, v) of each target in its patch
    rc = np.minimum(np.maximum(np.rint(local).astype(np.int64), 0), p - 1)
    chosen = flat[rc[:, 1] * (k * p) + ar * p + rc[:, 0]].astype(np.int64)
    # A fragment of a few pixels (the hue split leaves some at a disc's rim) is never what a
    # target points at: its patch looks further, like a target on the background.
    own = lab3 == chosen.astype(labels.dtype)[None, :, None]  # (row, patch, column): in the chosen component
    own8 = own.view(np.uint8).reshape(p, k * p)
    pixels = cv2.reduce(own8, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(k, p).sum(axis=1)
    fragment = config.min_area_px / 4
    miss = np.flatnonzero(border[chosen] | (pixels < fragment))
    if miss.size:
        sub = lab3[:, miss, :]
        chosen[miss] = _nearest_components(sub, local[miss], border, fragment)
        none = np.iinfo(labels.dtype).max  # the label of no component
        own[:, miss] = sub == np.where(chosen[miss] > 0, chosen[miss], none).astype(labels.dtype)[None, :, None]
    found = chosen > 0

    # Moments of each chosen component, weighted by chroma within its mask dilated by one pixel.
    grown8 = cv2.dilate(own8, _KERNEL_3X3, dst=mask)  # (the mask is spent)
    floor8 = int(round(config.floor_chroma * 255))
    wgt = cv2.multiply(cv2.subtract(chroma8, floor8, dst=chroma8), grown8, dst=chroma8)  # (row, patch x column), 0..255
    # Sums over each patch's columns (of w and of w y) and rows (of w), then the moments from
    # them: integers all, exact in any order (float32 holds the column sums exactly: under 2^24).
    # einsum and an integer product, not a floating-point matrix product: BLAS threads stall
    # under load.
    sums = np.empty((3, k, p), np.int64)
    sums[::2] = np.einsum("ry,yx->rx", _column_basis(p), wgt, dtype=np.float32).reshape(2, k, p)  # w, w y
    sums[1] = cv2.reduce(wgt.reshape(p * k, p), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(p, k).T  # (patch, row): w
    # m[s, i, j]: sum over patch i of the weights of sums[s] times 1, x (or y), x^2 (or y^2).
    m = (sums.reshape(3 * k, p) @ _moment_basis(p)).reshape(3, k, 3).astype(np.float64)
    sw = m[0, :, 0]
    # The weight of the blob's interior (the largest 3x3 mean of its weights) turns the summed
    # weights into the area the disc covers, however far the mask reaches into the top around it
    # (a dark top lets blends of disc and top pass, a light one does not).
    box = cv2.boxFilter(wgt, cv2.CV_16U, (3, 3), dst=labels if few else None, normalize=False)  # (labels spent)
    box = cv2.bitwise_and(box, box, mask=own8)
    peak = cv2.reduce(box, 0, cv2.REDUCE_MAX).reshape(k, p).max(axis=1).astype(np.float64) / 9.0
    area = np.where(peak > 0, sw / np.maximum(peak, 1e-9), 0.0)
    ok = found & (sw > 0) & (area >= config.min_area_px) & (area <= config.max_area_px)
    sw = np.where(ok, sw, 1.0)
    # (mx, my), (mean of x^2, of y^2), mean of x y
    mean = m[:2, :, 1] / sw
    mean2 = m[:2, :, 2] / sw
    mx, my = mean
    cxx, cyy = np.maximum(mean2 - mean * mean, 0.0)
    cxy = m[2, :, 1] / sw - mx * my
    # Colour: mean hue, saturation and value of the blob's pixels in a 5x5 window at its centroid
    # (hue as the mean difference to the window's first blob pixel, wrapped to half a turn).
    centre = np.minimum(np.maximum(np.rint(mean).astype(np.int64), 2), p - 3)
    at = (centre[1] * (k * p) + ar * p + centre[0])[:, None] + _window5(k * p)[None, :]  # (patch, window pixel)
    inside = own8.reshape(-1)[at].view(bool)
    n_in = np.maximum(inside.sum(axis=1), 1)
    hsv_w = hsv.reshape(-1, 3)[at]  # (patch, window pixel, channel)
    hue_w = hsv_w[:, :, 0].astype(np.int16)
    ref_hue = hue_w[ar, np.argmax(inside, axis=1)]
    dh = (hue_w - ref_hue[:, None] + 90) % 180 - 90
    mean_dh = np.where(inside, dh, 0).sum(axis=1) / n_in
    sat = np.where(inside, hsv_w[:, :, 1], 0).sum(axis=1) / (255.0 * n_in)
    val = np.where(inside, hsv_w[:, :, 2], 0).sum(axis=1) / (255.0 * n_in)
    uv = np.column_stack([mx, my]) + origin
    # One blob seen from two targets of one frame: keep one copy.
    keep = ok.copy()
    if k > 1:
        d2 = np.square(uv[:, None, 0] - uv[None, :, 0]) + np.square(uv[:, None, 1] - uv[None, :, 1])
        dup = (d2 < 1.0) & ok[:, None] & ok[None, :] & (ar[:, None] < ar[None, :])  # j copies an earlier i
        if len(parts) > 1:
            dup &= frame_of[:, None] == frame_of[None, :]
        keep &= ~dup.any(axis=0)
    uv, area = uv[keep], area[keep]
    cxx, cyy, cxy = cxx[keep], cyy[keep], cxy[keep]
    hue = (2.0 * (ref_hue[keep] + mean_dh[keep])) % 360.0
    sat, val = sat[keep], val[keep]
    tr = cxx + cyy
    disc = np.sqrt(np.square(cxx - cyy) + 4 * np.square(cxy))
    l1 = (tr + disc) / 2
    l2 = np.maximum((tr - disc) / 2, 0.0)
    roundness = np.sqrt(l2 / np.maximum(l1, 1e-12))
    fill = area / np.maximum(4 * np.pi * np.sqrt(l1 * l2), 1e-12)
    colour = table.classify(hue, sat, val, blend=_MASK_SAT_FACTOR)
    if len(parts) == 1:
        out[parts[0][0]] = Blobs(uv, area, colour, hue, sat, val, roundness, fill, table.names)
        return out
    bounds = np.searchsorted(frame_of[keep], np.arange(len(images) + 1))
    for f in range(len(images)):
        s = slice(bounds[f], bounds[f + 1])
        if s.start < s.stop:
            out[f] = Blobs(uv[s], area[s], colour[s], hue[s], sat[s], val[s], roundness[s], fill[s], table.names)
    return out


def detect(
    image: np.ndarray,
    table: ColourTable,
    config: DetectConfig | None = None,
    *,
    targets: np.ndarray | None = None,
    gains: np.ndarray | None = None,
) -> Blobs:
    """Every marker-coloured blob of a frame, with sub-pixel centroids and colour classes.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` BGR uint8 frame.
    table:
        The colour classes (:class:`ColourTable`).
    config:
        Detection settings (defaults when None).
    targets:
        ``(K, 2)`` pixel positions where blobs are expected (e.g. the tracker's predicted disc
        positions): only patches around them are examined, the find pass is skipped.

    Returns
    -------
    The :class:`Blobs` of the frame (empty arrays when there are none).
    """
    cfg = config if config is not None else DetectConfig()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise VisionError(f"detect: expected an (H, W, 3) uint8 BGR image, got {image.shape} {image.dtype}")
    cand = find_candidates(image, table, cfg, gains) if targets is None else np.asarray(targets, np.float64)
    return refine(image, cand, table, cfg, gains)
