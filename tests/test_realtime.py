"""Thread scheduling helpers (robots.realtime) and the transport's direct path on a real pty."""

from __future__ import annotations

import os
import select
import threading
import time
import tty

import pytest

from robots.realtime import nice_threads, share_one_processor, thread_nice
from robots.transport import Transport


def test_nice_threads_sets_one_thread_and_leaves_the_caller():
    before = thread_nice()
    seen: list[int] = []
    errors: list[str | None] = []
    ready, done = threading.Event(), threading.Event()

    def worker() -> None:
        ready.set()
        done.wait(5.0)
        seen.append(thread_nice())

    t = threading.Thread(target=worker)
    t.start()
    try:
        ready.wait(5.0)
        errors.append(nice_threads([t], min(19, before + 3)))  # raising it needs no privilege
    finally:
        done.set()
        t.join(5.0)
    assert errors == [None]
    assert seen == [min(19, before + 3)]
    assert thread_nice() == before


def test_nice_threads_refuses_a_value_out_of_range():
    assert "not in -20..19" in (nice_threads([0], 25) or "")


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no processor affinity on this system")
def test_share_one_processor_puts_the_threads_on_the_last_allowed_one_and_leaves_the_caller():
    allowed = os.sched_getaffinity(0)
    seen: list[set[int]] = []
    ready, done = threading.Event(), threading.Event()

    def worker() -> None:
        ready.set()
        done.wait(5.0)
        seen.append(os.sched_getaffinity(0))

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for t in threads:
        t.start()
    try:
        for _ in threads:
            ready.wait(5.0)
        assert share_one_processor(threads) is None
    finally:
        done.set()
        for t in threads:
            t.join(5.0)
    expected = {max(allowed)} if len(allowed) > 1 else allowed
    assert seen == [expected] * 3
    assert os.sched_getaffinity(0) == allowed


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    yield master, path
    os.close(master)
    os.close(slave)


def test_transport_on_a_pty_writes_and_reads_the_bytes_whole(pty_pair):
    master, path = pty_pair
    with Transport(path) as transport:
        assert transport._fd is not None  # a tty: read and written on its descriptor
        transport.write(b"D,12,-12\r")
        deadline = time.monotonic() + 2.0
        got = b""
        while not got.endswith(b"\r") and time.monotonic() < deadline:
            if select.select([master], [], [], 0.1)[0]:
                got += os.read(master, 64)
        assert got == b"D,12,-12\r"
        os.write(master, b"d\r\n")
        assert transport.read_until(time.monotonic() + 2.0) == b"d\r\n"
        assert transport.read_until(time.monotonic() + 0.01) == b""


def test_transport_on_a_pty_discards_what_is_waiting(pty_pair):
    master, path = pty_pair
    with Transport(path) as transport:
        os.write(master, b"d\r\nlate junk\r\n")
        assert select.select([transport._fd], [], [], 5.0)[0]  # the pty carried them to this side
        transport.discard_input()
        assert transport.read_until(time.monotonic() + 0.01) == b""
        os.write(master, b"b,5.02,5.01\r\n")
        assert transport.read_until(time.monotonic() + 2.0) == b"b,5.02,5.01\r\n"
