"""The recorder: writes a run log tick by tick, crash-safe at every tick boundary.

Crash safety. MCAP's chunked writer keeps the chunk in progress in memory. :meth:`Recorder.end_tick`
writes the tick's ``/tick`` marker, then closes the chunk (compressed, with its CRC and message
index) and hands it to the operating system, so a process killed with SIGKILL after ``end_tick``
returns leaves a file that reads through that tick: the reader walks the data section record by
record and stops at the first torn record. With ``flush_every=k`` the chunk is closed every ``k``
ticks instead (fewer, better compressed chunks; a crash then loses up to ``k - 1`` ended ticks).
``fsync=True`` also asks the kernel to put the bytes on the disk at every flush, which a power cut
needs and a killed process does not. :meth:`Recorder.close` writes MCAP's summary and footer, so a
cleanly closed run is indexed for seeking readers (Foxglove, ``mcap info``).

Nothing is overwritten: the file is created exclusively unless ``overwrite=True``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from recordings import schema
from recordings.errors import PayloadError, RecordingError, RunExistsError

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

#: Chunks are closed by end_tick, never by size: a chunk never splits a tick.
_CHUNK_SIZE = 1 << 40


#: The one encoder of every message (json.dumps with options builds a new one per call).
_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def _dumps(payload: dict[str, Any]) -> bytes:
    # repr-exact floats (json uses float.__repr__), no NaN/inf: they are not JSON.
    return _ENCODER.encode(payload).encode()


def nanoseconds(t: float) -> int:
    """Run-clock time ``t`` (s) as MCAP's integer nanoseconds (log and publish time)."""
    return int(round(t * 1e9))


class Recorder:
    """Write one run to an MCAP file.

    Parameters
    ----------
    path:
        The run file (``.mcap``). Its folder must exist.
    manifest:
        What the run is (see :func:`recordings.manifest.build_manifest`); ``schema_version`` is set
        here. Written once, before the first tick, and made durable at once.
    overwrite:
        Replace an existing file; without it an existing file raises :class:`RunExistsError`.
    flush_every:
        Close the chunk (and hand it to the OS) every this many ended ticks (default 1).
    fsync:
        Also ``fsync`` the file at every flush (durability across a power cut).
    compression:
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``: compression of each chunk.

    Example
    -------
    >>> import tempfile, pathlib
    >>> from recordings.reader import RunLog
    >>> from recordings.writer import Recorder
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.mcap"
    >>> with Recorder(path, manifest={"command": "doc"}) as rec:
    ...     rec.log("/events", {"level": "info", "kind": "stop", "text": "end", "robot": None}, tick=0, t=0.0)
    ...     rec.end_tick(0, 0.0)
    >>> [(k, t, sorted(msgs)) for k, t, msgs in RunLog.open(path).ticks()]
    [(0, 0.0, ['/events'])]
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        manifest: dict[str, Any],
        overwrite: bool = False,
        flush_every: int = 1,
        fsync: bool = False,
        compression: str = "zstd",
    ) -> None:
        self.path = Path(path)
        if flush_every < 1:
            raise RecordingError(f"flush_every must be >= 1, got {flush_every}")
        if compression not in _COMPRESSION:
            raise RecordingError(f"compression {compression!r}: one of {', '.join(_COMPRESSION)}")
        self.flush_every = int(flush_every)
        self.fsync = bool(fsync)
        try:
            self._file: IO[bytes] = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise RunExistsError(f"{self.path}: a run is already recorded there (choose another name or overwrite it)") from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create the run file: {exc.strerror or exc}") from None
        try:
            self._start(manifest, compression)
        except BaseException:
            self._file.close()
            if not overwrite:
                self.path.unlink(missing_ok=True)  # we created it: leave no half-started run behind
            raise

    def _start(self, manifest: dict[str, Any], compression: str) -> None:
        self._writer = Writer(self._file, chunk_size=_CHUNK_SIZE, compression=_COMPRESSION[compression])
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._tick: int | None = None  # tick in progress (messages logged, not ended)
        self._last_ended: int | None = None
        self._unflushed = 0
        self.ticks = 0
        self.closed = False
        version = f"{schema.SCHEMA_VERSION[0]}.{schema.SCHEMA_VERSION[1]}"
        software = manifest.get("software", {})
        library = f"{software.get('name', 'flocklab')} {software.get('version', '')}".strip()
        self._writer.start(profile="", library=library)
        self._writer.add_metadata(schema.METADATA_NAME, {"schema_version": version})
        full = {"schema_version": list(schema.SCHEMA_VERSION), **{k: v for k, v in manifest.items() if k != "schema_version"}}
        full.setdefault("software", {"name": "flocklab", "version": ""})
        full.setdefault("command", "")
        full.setdefault("start_time", "")
        self.manifest = full
        self._add(schema.MANIFEST, full, tick=0, t=0.0)
        self._flush()

    # -- writing -----------------------------------------------------------------------------

    def log(self, topic: str, payload: dict[str, Any], *, tick: int, t: float) -> None:
        """Add one message of ``topic`` to tick ``tick`` (time ``t``, s, run clock).

        Ticks only go forward: a message for a tick already ended raises :class:`PayloadError`.
        """
        if topic in (schema.MANIFEST, schema.TICK):
            raise PayloadError(f"{self.path}: {topic} is written by the recorder itself")
        self._check_open()
        if self._last_ended is not None and tick <= self._last_ended:
            raise PayloadError(f"{self.path}: {topic} for tick {tick}, but tick {self._last_ended} is already ended")
        if self._tick is not None and tick != self._tick:
            raise PayloadError(f"{self.path}: {topic} for tick {tick} while tick {self._tick} is not ended")
        missing = [f for f in schema.required_fields(topic) if f not in payload]
        if missing:
            raise PayloadError(f"{self.path}: {topic} message lacks {', '.join(missing)}")
        self._tick = tick
        self._add(topic, payload, tick=tick, t=t)

    def end_tick(self, tick: int, t: float) -> None:
        """Mark tick ``tick`` complete; after the chunk flush (every ``flush_every`` ticks) it survives a crash."""
        self._check_open()
        if self._tick is not None and tick != self._tick:
            raise PayloadError(f"{self.path}: end of tick {tick} while tick {self._tick} is in progress")
        if self._last_ended is not None and tick <= self._last_ended:
            raise PayloadError(f"{self.path}: tick {tick} ends after tick {self._last_ended}")
        self._add(schema.TICK, {"tick": int(tick), "t": float(t), "ended": self.ticks}, tick=tick, t=t)
        self._tick = None
        self._last_ended = tick
        self.ticks += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every:
            self._flush()

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.closed:
            raise RecordingError(f"{self.path}: the recording is closed")

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name, body = schema.schema_for(topic)
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(name, schema.SCHEMA_ENCODING, json.dumps(body).encode())
                self._schemas[name] = sid
            cid = self._writer.register_channel(topic, schema.MESSAGE_ENCODING, sid)
            self._channels[topic] = cid
        return cid

    def _add(self, topic: str, payload: dict[str, Any], *, tick: int, t: float) -> None:
        if not (isinstance(tick, int) and 0 <= tick < 2**32):
            raise PayloadError(f"{self.path}: {topic}: tick must be an integer in 0..2^32-1, got {tick!r}")
        if not (math.isfinite(t) and t >= 0):
            raise PayloadError(f"{self.path}: {topic}: time must be a finite number of seconds >= 0, got {t!r}")
        try:
            data = _dumps(payload)
        except (TypeError, ValueError) as exc:
            raise PayloadError(f"{self.path}: {topic} at tick {tick}: not JSON-ready ({exc})") from None
        ns = nanoseconds(t)
        self._writer.add_message(self._channel(topic), log_time=ns, data=data, publish_time=ns, sequence=tick)

    def _flush(self) -> None:
        self._writer.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._unflushed = 0
