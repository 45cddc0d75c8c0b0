"""Synthetic cameras: the renderer's view of a stream of scenes, as frame sources.

Each frame is rendered from a :class:`~vision.scene.Scene` through one calibrated camera and
carries its truth (:class:`~vision.truth.FrameTruth`); its timestamp is the scene's time, seconds
on the run clock. Same interface as the sources that read cameras and files
(:class:`~vision.sources.FrameSource`).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from calibration.camera import CameraModel
from vision.degrade import Degradations
from vision.frames import Frame
from vision.render import Renderer
from vision.scene import Scene
from vision.sources import FrameSourceBase


class SyntheticSource(FrameSourceBase):
    """A camera's rendered view of a stream of scenes; every frame carries its truth.

    Parameters
    ----------
    renderer:
        The renderer (its marker configuration is what the robots wear).
    camera:
        The calibrated camera; its ``name`` names the frames.
    scenes:
        Scenes in time order (a list, or a generator such as :func:`vision.motion.random_motion`
        sliced with :func:`itertools.islice`); each scene's ``t`` becomes the frame's timestamp.
    degradations:
        What the camera does to its images (default: none). The attribute of the same name may be
        reassigned between reads: a lighting change or a white-balance jump in mid-run.
    rng:
        Seed or generator of the sensor noise.
    fail_after:
        After this many frames the camera goes dark: ``read()`` returns ``None`` (the stream
        of scenes is still consumed, so sources sharing it stay in step).
    """

    def __init__(
        self,
        renderer: Renderer,
        camera: CameraModel,
        scenes: Iterable[Scene],
        degradations: Degradations | None = None,
        *,
        rng: np.random.Generator | int | None = None,
        fail_after: int | None = None,
    ) -> None:
        self.renderer = renderer
        self.model = camera
        self.camera = camera.name
        self.degradations = degradations if degradations is not None else Degradations.none()
        self._scenes: Iterator[Scene] | None = iter(scenes)
        self._rng = np.random.default_rng(rng)
        self._fail_after = fail_after
        self._index = 0

    def read(self) -> Frame | None:
        """Render the next scene; ``None`` when the stream ends or the camera went dark."""
        if self._scenes is None:
            return None
        scene = next(self._scenes, None)
        if scene is None:
            self._scenes = None
            return None
        if self._fail_after is not None and self._index >= self._fail_after:
            self._index += 1
            return None
        rendered = self.renderer.render(self.model, scene, self.degradations, self._rng)
        frame = Frame(
            image=rendered.image, timestamp=scene.t, camera=self.camera, index=self._index, truth=rendered.truth
        )
        self._index += 1
        return frame

    def close(self) -> None:
        """Stop; further reads return ``None``."""
        self._scenes = None


def synthetic_sources(
    renderer: Renderer,
    cameras: Sequence[CameraModel],
    scenes: Iterable[Scene],
    degradations: Degradations | None = None,
    *,
    rng: np.random.Generator | int | None = None,
) -> tuple[SyntheticSource, ...]:
    """One :class:`SyntheticSource` per camera, all seeing the same stream of scenes.

    The stream is shared (:func:`itertools.tee`), so read the sources in step (one frame from
    each per tick); each camera gets its own noise generator spawned from ``rng``.
    """
    streams = itertools.tee(iter(scenes), len(cameras))
    gens = np.random.default_rng(rng).spawn(len(cameras))
    return tuple(
        SyntheticSource(renderer, cam, stream, degradations, rng=gen)
        for cam, stream, gen in zip(cameras, streams, gens, strict=True)
    )
