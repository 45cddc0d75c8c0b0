"""The Khepera II protocol layer: pure functions over bytes, no port."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots import protocol as p
from robots.errors import ProtocolError, RobotError

TERMINATORS = [b"\r", b"\n", b"\r\n"]
text_chars = st.characters(min_codepoint=0x20, max_codepoint=0x7E)


def args_for(spec: p.CommandSpec) -> st.SearchStrategy[tuple[int | str, ...]]:
    parts = []
    for arg in spec.args:
        if arg.kind == "text":
            parts.append(st.text(text_chars, max_size=30))
        else:
            parts.append(st.integers(arg.low, arg.high))
    return st.tuples(*parts)


def reply_values_for(spec: p.CommandSpec) -> st.SearchStrategy[tuple[int | str, ...]]:
    parts: list[st.SearchStrategy[int | str]] = []
    for kind in spec.reply:
        if kind == "int":
            parts.append(st.integers(-(2**31), 2**31 - 1))
        else:
            parts.append(st.from_regex(r"\A[0-9]\.[0-9]{2}\Z"))
    fixed = st.tuples(*parts)
    if not spec.reply_variable:
        return fixed
    extra = st.lists(st.integers(-1000, 1000), max_size=4).map(tuple)
    return st.tuples(fixed, extra).map(lambda t: t[0] + t[1])


command_and_args = st.sampled_from(sorted(p.COMMANDS)).flatmap(
    lambda letter: st.tuples(st.just(letter), args_for(p.COMMANDS[letter]))
)
command_and_reply = st.sampled_from(sorted(p.COMMANDS)).flatmap(
    lambda letter: st.tuples(st.just(letter), reply_values_for(p.COMMANDS[letter]))
)


def test_table_covers_the_documented_commands() -> None:
    assert set("ABCDEFGHIJKLNOPRWT") <= set(p.COMMANDS)
    assert not set("MQSUVXYZ") & set(p.COMMANDS)


def test_encode_examples() -> None:
    assert p.encode("D", 5, -5) == b"D,5,-5\r"
    assert p.encode("B") == b"B\r"
    assert p.encode("L", 1, 2, terminator=b"\n") == b"L,1,2\n"
    assert p.encode("G", 0, 0, terminator=b"\r\n") == b"G,0,0\r\n"
    assert p.encode("T", 1, "D,20") == b"T,1,D,20\r"


@pytest.mark.parametrize(
    ("letter", "args", "fragment"),
    [
        ("X", (), "unknown command letter"),
        ("d", (1, 2), "unknown command letter"),
        ("D", (1,), "takes 2"),
        ("D", (1, 2, 3), "takes 2"),
        ("D", (128, 0), "outside -127..127"),
        ("D", (0, -128), "outside -127..127"),
        ("P", (256, 0), "outside -255..255"),
        ("D", (1.0, 0), "must be an integer"),
        ("D", (True, 0), "must be an integer"),
        ("D", ("5", 0), "must be an integer"),
        ("I", (6,), "outside 0..5"),
        ("R", (64,), "outside 0..63"),
        ("T", (1, "a\rb"), "printable"),
        ("T", (1, "é"), "ASCII"),
    ],
)
def test_encode_rejects(letter: str, args: tuple[object, ...], fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        p.encode(letter, *args)  # type: ignore[arg-type]


def test_encode_rejects_odd_terminator() -> None:
    with pytest.raises(ProtocolError, match="terminator"):
        p.encode("E", terminator=b";")


def test_numpy_integers_are_accepted() -> None:
    np = pytest.importorskip("numpy")
    assert p.encode("D", np.int64(3), np.int32(-3)) == b"D,3,-3\r"


@settings(max_examples=300)
@given(command_and_args, st.sampled_from(TERMINATORS))
def test_command_round_trip(case: tuple[str, tuple[int | str, ...]], terminator: bytes) -> None:
    letter, args = case
    wire = p.encode(letter, *args, terminator=terminator)
    assert wire.endswith(terminator) and wire.count(b"\r") + wire.count(b"\n") == len(terminator)
    assert p.parse_command(wire[: -len(terminator)]) == p.Command(letter, args)


@settings(max_examples=300)
@given(command_and_reply, st.sampled_from(TERMINATORS))
def test_reply_round_trip(case: tuple[str, tuple[int | str, ...]], terminator: bytes) -> None:
    """The emulator's reply encoder and the host's reader/checker agree for every command."""
    letter, values = case
    wire = p.encode_reply(letter, *values, terminator=terminator)
    items = p.LineReader().feed(wire)
    assert len(items) == 1
    reply = p.check_reply(letter, items[0])
    assert reply.letter == letter.lower()
    assert reply.values == values
    assert reply.raw == wire[: -len(terminator)]


@settings(max_examples=200)
@given(
    st.lists(command_and_reply, min_size=1, max_size=8),
    st.sampled_from(TERMINATORS),
    st.data(),
)
def test_reader_reassembles_any_split(
    cases: list[tuple[str, tuple[int | str, ...]]], terminator: bytes, data: st.DataObject
) -> None:
    stream = b"".join(p.encode_reply(c, *v, terminator=terminator) for c, v in cases)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    reader = p.LineReader()
    items: list[p.Item] = []
    for start, end in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        items.extend(reader.feed(stream[start:end]))
    assert [p.check_reply(c, item).values for (c, _), item in zip(cases, items, strict=True)] == [
        v for _, v in cases
    ]
    assert reader.pending == b""


def test_reader_classifies_banner_not_found_and_junk() -> None:
    reader = p.LineReader()
    items = reader.feed(
        b"\r\nROM of minirobot KHEPERA II Rev. 5.02\r\nSerial Communication Protocol\r\n"
        b"\xff\x00garbage\nCommand not found\r\n\r\n\rd\r\ne,1,-2\r\ne,3"
    )
    assert [type(i) for i in items] == [p.Junk, p.Junk, p.Junk, p.NotFound, p.Reply, p.Reply]
    assert items[0].raw.startswith(b"ROM")
    assert p.speeds(items[5]) == (1, -2)
    assert reader.pending == b"e,3"
    assert p.speeds(reader.feed(b",4\r\n")[0]) == (3, 4)


def test_reader_bounds_long_lines() -> None:
    reader = p.LineReader(max_line=16)
    items = reader.feed(b"x" * 40)
    assert items == [p.Junk(b"x" * 16)]
    assert reader.pending == b""
    # the tail of the over-long line is discarded, even if it looks like a reply
    assert reader.feed(b"e,1,2 tail\r\ne,5,6\r\n") == [p.Reply("e", (5, 6), b"e,5,6")]


def test_reader_clear_forgets_partial_line() -> None:
    reader = p.LineReader()
    reader.feed(b"e,1")
    reader.clear()
    assert reader.feed(b"d\r\n") == [p.Reply("d", (), b"d")]


@settings(max_examples=400)
@given(st.binary(max_size=600), st.lists(st.integers(0, 600), max_size=6))
def test_garbage_never_raises(data: bytes, cuts: list[int]) -> None:
    reader = p.LineReader()
    for start, end in zip([0, *sorted(cuts)], [*sorted(cuts), len(data)], strict=True):
        for item in reader.feed(data[start:end]):
            assert isinstance(item, p.Reply | p.NotFound | p.Junk)
            assert len(item.raw) <= reader.max_line + 2
            for letter in p.COMMANDS:
                try:
                    p.check_reply(letter, item)
                except ProtocolError:
                    pass
    assert len(reader.pending) <= reader.max_line


@settings(max_examples=300)
@given(st.binary(max_size=80))
def test_parse_line_and_parse_command_only_raise_protocol_error(line: bytes) -> None:
    assert isinstance(p.parse_line(line), p.Reply | p.NotFound | p.Junk)
    try:
        p.parse_command(line)
    except ProtocolError as error:
        assert isinstance(error, RobotError)


@pytest.mark.parametrize(
    ("letter", "line", "fragment"),
    [
        ("E", b"d", "expected reply 'e'"),
        ("E", b"e,1", "expected 2 value"),
        ("E", b"e,1,x", "not an integer"),
        ("D", b"d,1", "expected 0 value"),
        ("N", b"n,1,2,3,4,5,6,7", "expected 8 value"),
        ("E", b"Command not found", "Command not found"),
        ("E", b"ROM of minirobot", "junk"),
    ],
)
def test_check_reply_rejects(letter: str, line: bytes, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        p.check_reply(letter, p.parse_line(line))


def test_decoders() -> None:
    assert p.speeds(p.parse_line(b"e,48,-48")) == (48, -48)
    assert p.positions(p.parse_line(b"h,-2147483648,2147483647")) == (-(2**31), 2**31 - 1)
    assert p.proximity(p.parse_line(b"n,0,1,2,3,4,5,6,1023")) == (0, 1, 2, 3, 4, 5, 6, 1023)
    assert p.ambient(p.parse_line(b"o,480,481,482,483,484,485,486,487"))[7] == 487
    assert p.version(p.parse_line(b"b,5.02,5.01")) == ("5.02", "5.01")
    assert p.version(p.parse_line(b"b,5,6")) == ("5", "6")
    assert p.analog(p.parse_line(b"i,512")) == 512
    assert p.extension_byte(p.parse_line(b"r,255")) == 255
    k = p.status(p.parse_line(b"k,1,0,-3,0,1,7"))
    assert k.left == p.WheelStatus(True, 0, -3)
    assert k.right == p.WheelStatus(False, 1, 7)
    with pytest.raises(ProtocolError):
        p.speeds(p.parse_line(b"h,1,2"))


def test_parse_line_tolerates_spaces_and_trailing_cr() -> None:
    assert p.parse_line(b"e, 1, -2\r") == p.Reply("e", (1, -2), b"e, 1, -2\r")


@pytest.mark.parametrize(
    "line",
    [b"D,1", b"D,1,2,3", b"D,a,1", b"D,200,0", b"D;1,2", b"B,1", b"E,", b"X", b"d,1,1", b""],
)
def test_parse_command_rejects(line: bytes) -> None:
    with pytest.raises(ProtocolError):
        p.parse_command(line)


def test_encode_reply_rejects_bad_text() -> None:
    with pytest.raises(ProtocolError):
        p.encode_reply("b", "5,02", "5.01")
    with pytest.raises(ProtocolError):
        p.encode_reply("x")
