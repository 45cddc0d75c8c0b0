"""Where rerun data goes: a file, a viewer spawned or connected to, or a gRPC server of our own.

The options follow rerun's own convention (``--save out.rrd | --spawn | --serve``, as
``rr.script_add_args`` gives every rerun example), with one difference: ``--serve`` binds
127.0.0.1 unless a host is given, where rerun's server binds every interface (0.0.0.0): a run
should not be visible to the whole lab network by default.

>>> from recordings.rerun_sinks import ViewerTarget
>>> ViewerTarget(save="run.rrd").describe()
'rerun recording run.rrd'
>>> ViewerTarget(serve=True).describe()
'rerun server rerun+http://127.0.0.1:9876/proxy'
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from recordings.errors import RecordingError, RunExistsError

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

DEFAULT_PORT = 9876


@dataclass(frozen=True)
class ViewerTarget:
    """One destination for rerun data (exactly one of ``save``, ``spawn``, ``serve``, ``connect``).

    Attributes
    ----------
    save:
        Write a ``.rrd`` file here.
    spawn:
        Start a rerun viewer on this machine (listening on ``port``) and stream to it.
    serve:
        Host a gRPC server on ``host:port``; viewers connect with ``rerun --connect <url>``.
    connect:
        Stream to a viewer or server already running at this ``rerun+http://.../proxy`` URL.
    host:
        Address ``serve`` binds (default 127.0.0.1: this machine only; ``0.0.0.0``: every interface).
    port:
        TCP port of ``spawn`` and ``serve``.
    overwrite:
        With ``save``: replace an existing file (else :class:`RunExistsError`).
    """

    save: Path | str | None = None
    spawn: bool = False
    serve: bool = False
    connect: str | None = None
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    overwrite: bool = False

    def __post_init__(self) -> None:
        chosen = [self.save is not None, self.spawn, self.serve, self.connect is not None]
        if sum(chosen) != 1:
            raise ValueError("ViewerTarget: give exactly one of save, spawn, serve, connect")
        if not 0 < self.port < 65536:
            raise ValueError(f"ViewerTarget.port: {self.port} is not a TCP port")

    @property
    def url(self) -> str | None:
        """The gRPC URL a viewer uses (serve, connect) or we stream to (spawn); None for a file."""
        if self.connect is not None:
            return self.connect
        if self.serve:
            shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
            return f"rerun+http://{shown}:{self.port}/proxy"
        if self.spawn:
            return f"rerun+http://127.0.0.1:{self.port}/proxy"
        return None

    def describe(self) -> str:
        """One line for the operator: where the data goes."""
        if self.save is not None:
            return f"rerun recording {self.save}"
        kind = "server" if self.serve else "viewer"
        return f"rerun {kind} {self.url}"


def open_stream(
    application_id: str,
    target: ViewerTarget,
    *,
    blueprint: rrb.Blueprint | None = None,
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A new ``RecordingStream`` sending to ``target``, with ``blueprint`` as its default layout.

    Raises :class:`RunExistsError` when ``target.save`` exists and ``overwrite`` is not set, and
    :class:`RecordingError` naming the file when its folder does not exist.
    """
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if target.save is not None:
        path = Path(target.save)
        if path.exists() and not target.overwrite:
            raise RunExistsError(f"{path}: exists; refusing to overwrite it (ask for overwrite/--force)")
        if not path.parent.is_dir():
            raise RecordingError(f"{path}: folder {path.parent} does not exist")
        rec.save(path, default_blueprint=blueprint)
    elif target.serve:
        rec.set_sinks(
            rr.GrpcServerSink(bind_ip=target.host, port=target.port), default_blueprint=blueprint
        )
    elif target.spawn:
        rec.spawn(port=target.port, default_blueprint=blueprint)
    else:
        rec.connect_grpc(target.connect, default_blueprint=blueprint)
    return rec
