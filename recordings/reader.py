"""The reader: a run log tick by tick, with a torn tail reported instead of raised.

The reader walks the file's data section record by record (MCAP's stream reader, chunk CRCs
checked), so it needs neither the summary nor the footer a clean close writes. Messages are handed
out per complete tick, i.e. once the tick's ``/tick`` marker has been read; whatever follows the last
marker (a tick cut short, a chunk cut by a crash, a missing footer) is reported in
:attr:`RunLog.torn`, never raised.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from recordings import schema
from recordings.errors import NotARunError, RecordingError, SchemaVersionError

# What a cut or corrupted file makes the mcap stream reader (and json) raise.
_TORN = (McapError, struct.error, ValueError, EOFError, KeyError, IndexError, OverflowError,
         MemoryError, zstandard.ZstdError)


def _parse_version(text: str, path: Path) -> tuple[int, int]:
    try:
        major, minor = (int(x) for x in str(text).split("."))
    except ValueError:
        raise NotARunError(f"{path}: schema_version {text!r} is not MAJOR.MINOR") from None
    return major, minor


class RunLog:
    """A recorded run opened for reading (use :meth:`open`).

    Attributes
    ----------
    path:
        The run file.
    manifest:
        The run's manifest (dict), as written by the recorder.
    version:
        ``(major, minor)`` schema version the run was written with.
    """

    def __init__(self, path: Path, manifest: dict[str, Any], version: tuple[int, int]) -> None:
        self.path = path
        self.manifest = manifest
        self.version = version
        self._torn: str | None = None
        self._scanned = False
        self._last_tick: int | None = None
        self._tick_count = 0

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> RunLog:
        """Open a run: checks it is a flocklab run of a readable schema version and reads its manifest.

        Raises :class:`NotARunError` for a missing file or a file that is not a run,
        :class:`SchemaVersionError` for a newer major version.
        """
        p = Path(path)
        if not p.is_file():
            raise NotARunError(f"{p}: no such run file")
        version: tuple[int, int] | None = None
        try:
            with p.open("rb") as f:
                reader = StreamReader(f, validate_crcs=True, record_size_limit=max(1, p.stat().st_size))
                for record in reader.records:
                    if isinstance(record, Metadata) and record.name == schema.METADATA_NAME:
                        version = _parse_version(record.metadata.get("schema_version", ""), p)
                        _check_version(version, p)
                    elif isinstance(record, Message):
                        if version is None:
                            break
                        manifest = json.loads(record.data)
                        if not isinstance(manifest, dict):
                            break
                        return cls(p, manifest, version)
        except RecordingError:
            raise
        except _TORN as exc:
            raise NotARunError(f"{p}: not a readable flocklab run: its start is missing or damaged ({exc})") from None
        raise NotARunError(f"{p}: not a flocklab run (no '{schema.METADATA_NAME}' schema version and manifest at its start)")

    # -- reading -----------------------------------------------------------------------------

    def ticks(self, topics: Iterable[str] | None = None) -> Iterator[tuple[int, float, dict[str, list[dict[str, Any]]]]]:
        """Yield ``(tick, t, {topic: [payloads]})`` per complete tick, in order.

        ``topics`` keeps only those topics (the ``/tick`` marker is never in the dict). After the
        last complete tick the iteration ends; :attr:`torn` says what followed it, if anything.
        """
        wanted = None if topics is None else set(topics)
        pending: dict[str, list[dict[str, Any]]] = {}
        pending_count = 0
        channels: dict[int, str] = {}
        last: int | None = None
        count = 0
        good_offset = 0
        torn: str | None = None
        size = self.path.stat().st_size
        with self.path.open("rb") as f:
            reader = StreamReader(f, validate_crcs=True, record_size_limit=max(1, size))
            records = reader.records
            closed = False
            data_end = False
            manifest_seen = False
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except _TORN as exc:
                    why = f"{type(exc).__name__}: {exc}".rstrip(": ")
                    if data_end:
                        torn = (f"{self.path}: the summary after the data is cut or damaged ({why}); every tick "
                                f"through {last} is intact, only the index for seeking readers is lost")
                    else:
                        torn = _describe(self.path, last, good_offset, size, pending_count, why)
                    break
                if isinstance(record, DataEnd):
                    data_end = True
                    continue
                if isinstance(record, Footer):
                    closed = True
                    continue
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                    continue
                if not isinstance(record, Message):
                    continue
                topic = channels.get(record.channel_id)
                if topic is None:
                    torn = _describe(self.path, last, good_offset, size, pending_count,
                                     f"message on unknown channel {record.channel_id}")
                    break
                if topic == schema.MANIFEST and not manifest_seen:
                    manifest_seen = True
                    good_offset = f.tell()
                    continue
                keep = topic == schema.TICK or wanted is None or topic in wanted
                try:
                    payload = json.loads(record.data) if keep else None
                except ValueError as exc:
                    torn = _describe(self.path, last, good_offset, size, pending_count, f"{topic}: bad JSON ({exc})")
                    break
                if topic == schema.TICK:
                    try:
                        tick, t = int(payload["tick"]), float(payload["t"])
                        ended = int(payload.get("ended", count))
                    except (KeyError, TypeError, ValueError, AttributeError) as exc:
                        torn = _describe(self.path, last, good_offset, size, pending_count, f"bad /tick marker ({exc!r})")
                        break
                    if ended != count:
                        torn = _describe(self.path, last, good_offset, size, pending_count,
                                         f"{ended - count} ticks missing before tick {tick}: a damaged record was skipped")
                        break
                    last, count = tick, count + 1
                    good_offset = f.tell()
                    out, pending, pending_count = pending, {}, 0
                    yield tick, t, out
                    continue
                pending_count += 1
                if keep:
                    pending.setdefault(topic, []).append(payload)
            if torn is None and pending_count:
                torn = (f"{self.path}: tick {'after ' + str(last) if last is not None else '0'} was not ended: "
                        f"{pending_count} messages after the last complete tick dropped")
            if torn is None and not closed:
                torn = (f"{self.path}: the recording was not closed (no MCAP footer): read through tick {last}, "
                        f"{size - good_offset} bytes after it")
        self._torn, self._scanned = torn, True
        self._last_tick, self._tick_count = last, count

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, float, dict[str, Any]]]:
        """Yield ``(topic, tick, t, payload)`` of every complete tick, in the order written."""
        for tick, t, msgs in self.ticks(topics):
            for topic, payloads in msgs.items():
                for payload in payloads:
                    yield topic, tick, t, payload

    @property
    def torn(self) -> str | None:
        """``None`` for a cleanly closed run; else where the tail was torn and what was lost.

        Reads the whole file the first time when no iteration has reached its end yet.
        """
        if not self._scanned:
            for _ in self.ticks(topics=()):
                pass
        return self._torn

    @property
    def last_tick(self) -> int | None:
        """Index of the last complete tick (``None``: no tick), after a full read."""
        if not self._scanned:
            self.torn  # noqa: B018 - reads the file
        return self._last_tick

    @property
    def tick_count(self) -> int:
        """Number of complete ticks, after a full read."""
        if not self._scanned:
            self.torn  # noqa: B018 - reads the file
        return self._tick_count


def read_run(path: str | os.PathLike[str]) -> RunLog:
    """Same as :meth:`RunLog.open`."""
    return RunLog.open(path)


def _check_version(version: tuple[int, int], path: Path) -> None:
    if version[0] > schema.SCHEMA_VERSION[0]:
        ours = f"{schema.SCHEMA_VERSION[0]}.{schema.SCHEMA_VERSION[1]}"
        raise SchemaVersionError(
            f"{path}: written with run-log schema {version[0]}.{version[1]}, newer than this reader's {ours}: "
            "update flocklab to read it"
        )


def _describe(path: Path, last: int | None, offset: int, size: int, pending: int, why: str) -> str:
    through = f"read through tick {last}" if last is not None else "no complete tick"
    partial = f", with {pending} messages of an unfinished tick" if pending else ""
    return (f"{path}: torn tail after byte {offset} of {size} ({why}); {through}; "
            f"the {size - offset} bytes after it are lost{partial}")
