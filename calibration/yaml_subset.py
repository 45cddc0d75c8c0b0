"""A strict parser for the small subset of YAML that calibration files use.

Why not ``cv2.FileStorage`` for reading: on malformed text (a truncated or hand-mangled file) it
raises bare ``cv2.error`` or ``SystemError`` at best, and we have seen it corrupt the heap and abort
the process ("double free or corruption") after a series of bad inputs. A calibration file is
operator-edited input, so it is parsed here, in Python, with errors that name the line. The files
we write stay readable by ``cv2.FileStorage`` (tested), and PyYAML is not a dependency.

The subset covers what OpenCV's FileStorage writes for scalars and matrices and what ROS
``camera_info`` files contain:

- a ``%YAML`` directive and ``---`` before the document, ``...`` after it, ``#`` comments;
- block mappings by indentation (spaces only), keys plain or quoted;
- block sequences (``- item``) and flow sequences of scalars (``[1, 2, 3]``, which may span lines);
- tags on mappings (``!!opencv-matrix``), kept in :attr:`Mapping.tag`;
- scalars: integers, floats (``1.``, ``.5``, ``1e-3``, ``.nan``, ``.inf``), single- or
  double-quoted strings, plain strings, and empty values (``None``).

Anything else (flow mappings, anchors, multi-line strings, nested flow sequences) is an error.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

_INT = re.compile(r"[-+]?[0-9]+\Z")
_FLOAT = re.compile(r"[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+|[0-9]+)(?:[eE][-+]?[0-9]+)?\Z")
_SPECIAL_FLOATS = {".nan": float("nan"), ".inf": float("inf"), "+.inf": float("inf"), "-.inf": float("-inf")}
_PLAIN_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*\Z")


class YamlSubsetError(ValueError):
    """The text is not in the supported subset; :attr:`line` is 1-based (0 for the whole text)."""

    def __init__(self, line: int, message: str) -> None:
        self.line = line
        self.message = message
        super().__init__(f"line {line}: {message}" if line else message)


class Mapping(dict[str, Any]):
    """A YAML mapping, in file order, with its tag (``"opencv-matrix"``) or ``""``."""

    tag: str = ""


@dataclass(frozen=True)
class _Line:
    number: int
    indent: int
    text: str


def _unquoted(text: str) -> tuple[list[tuple[int, str]], bool]:
    """The characters of ``text`` outside quoted strings, with their index, and whether every
    quoted string was closed (``\\`` escapes only inside double quotes)."""
    chars: list[tuple[int, str]] = []
    quote = ""
    i = 0
    while i < len(text):
        ch = text[i]
        if quote:
            if ch == "\\" and quote == '"':
                i += 1
            elif ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        else:
            chars.append((i, ch))
        i += 1
    return chars, not quote


def _strip_comment(text: str, number: int) -> str:
    """``text`` without a trailing ``# comment``; quotes are respected."""
    chars, closed = _unquoted(text)
    for i, ch in chars:
        if ch == "#" and (i == 0 or text[i - 1] in " \t"):
            return text[:i].rstrip()
    if not closed:
        raise YamlSubsetError(number, "unterminated quoted string")
    return text.rstrip()


def _lines(text: str) -> list[_Line]:
    if "\x00" in text:
        raise YamlSubsetError(0, "not a text file (contains NUL bytes)")
    out: list[_Line] = []
    started = False
    for number, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.lstrip(" ")
        if stripped.startswith("\t"):
            raise YamlSubsetError(number, "tabs are not allowed for indentation")
        content = _strip_comment(stripped, number)
        if not content:
            continue
        indent = len(raw) - len(stripped)
        if not started and indent == 0 and content.startswith("%"):
            if not re.fullmatch(r"%YAML[: ]1\.[0-9]+", content):
                raise YamlSubsetError(number, f"unknown directive {content[:20]!r} (only %YAML 1.x)")
            continue
        if indent == 0 and content == "---":
            if started or out:
                raise YamlSubsetError(number, "only one YAML document is supported")
            started = True
            continue
        if indent == 0 and content == "...":
            break
        out.append(_Line(number, indent, content))
    return _join_flow(out)


def _bracket_depth(text: str) -> int:
    chars, _ = _unquoted(text)
    return sum((ch == "[") - (ch == "]") for _, ch in chars)


def _join_flow(lines: list[_Line]) -> list[_Line]:
    """Join flow sequences that span several lines into their first line."""
    out: list[_Line] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        text = line.text
        depth = _bracket_depth(text)
        while depth > 0:
            i += 1
            if i >= len(lines):
                raise YamlSubsetError(line.number, "flow sequence '[' is never closed")
            text = f"{text} {lines[i].text}"
            depth = _bracket_depth(text)
        if depth < 0:
            raise YamlSubsetError(line.number, "unbalanced ']'")
        out.append(_Line(line.number, line.indent, text))
        i += 1
    return out


def _split_key(line: _Line) -> tuple[str, str]:
    """Split ``key: value`` into key and (possibly empty) value text."""
    text = line.text
    if text[0] in "\"'":
        quote = text[0]
        end = text.find(quote, 1)
        while quote == '"' and end > 0 and text[end - 1] == "\\":
            end = text.find(quote, end + 1)
        if end < 0 or not text[end + 1 :].startswith(":"):
            raise YamlSubsetError(line.number, f"expected 'key: value', got {text!r}")
        key = _scalar(text[: end + 1], line.number)
        rest = text[end + 2 :]
    else:
        match = re.search(r":(?: |\Z)", text)
        if match is None:
            raise YamlSubsetError(line.number, f"expected 'key: value', got {text!r}")
        key = text[: match.start()].strip()
        rest = text[match.end() :]
        if not _PLAIN_KEY.match(key):
            raise YamlSubsetError(line.number, f"unsupported key {key!r}")
    if not isinstance(key, str) or not key:
        raise YamlSubsetError(line.number, "empty key")
    return key, rest.strip()


def _unquote(text: str, number: int) -> str:
    quote = text[0]
    if len(text) < 2 or text[-1] != quote:
        raise YamlSubsetError(number, f"badly quoted string {text!r}")
    body = text[1:-1]
    if quote == "'":
        if re.search(r"(?<!')'(?!')", body.replace("''", "")):
            raise YamlSubsetError(number, f"badly quoted string {text!r}")
        return body.replace("''", "'")
    out = []
    i = 0
    escapes = {'"': '"', "\\": "\\", "n": "\n", "t": "\t", "/": "/"}
    while i < len(body):
        ch = body[i]
        if ch == "\\":
            if i + 1 >= len(body) or body[i + 1] not in escapes:
                raise YamlSubsetError(number, f"unsupported escape in {text!r}")
            out.append(escapes[body[i + 1]])
            i += 2
            continue
        if ch == '"':
            raise YamlSubsetError(number, f"badly quoted string {text!r}")
        out.append(ch)
        i += 1
    return "".join(out)


def _scalar(text: str, number: int) -> Any:
    text = text.strip()
    if text == "" or text in ("~", "null"):
        return None
    if text[0] in "\"'":
        return _unquote(text, number)
    if text[0] in "{&*|>!@`":
        raise YamlSubsetError(number, f"unsupported YAML value {text!r}")
    if text.startswith("- ") or text == "-":
        raise YamlSubsetError(number, f"unexpected sequence item {text!r}")
    if _INT.match(text):
        return int(text)
    if _FLOAT.match(text):
        return float(text)
    if text.lower() in _SPECIAL_FLOATS:
        return _SPECIAL_FLOATS[text.lower()]
    if ": " in text or text.endswith(":"):
        raise YamlSubsetError(number, f"unexpected mapping in value {text!r}")
    return text


def _split_flow_items(body: str, number: int) -> list[str]:
    items, start = [], 0
    for i, ch in _unquoted(body)[0]:
        if ch in "[]{}":
            raise YamlSubsetError(number, "nested flow collections are not supported")
        if ch == ",":
            items.append(body[start:i])
            start = i + 1
    items.append(body[start:])
    stripped = [item.strip() for item in items]
    if stripped == [""]:
        return []
    if stripped and stripped[-1] == "":  # a trailing comma
        stripped.pop()
    if any(item == "" for item in stripped):
        raise YamlSubsetError(number, "empty item in flow sequence")
    return stripped


def _value(text: str, number: int) -> Any:
    if text.startswith("["):
        if not text.endswith("]"):
            raise YamlSubsetError(number, f"text after flow sequence in {text!r}")
        return [_scalar(item, number) for item in _split_flow_items(text[1:-1], number)]
    return _scalar(text, number)


def _is_item(line: _Line) -> bool:
    """Whether ``line`` is a block sequence item (``- value`` or a bare ``-``)."""
    return line.text.startswith("- ") or line.text == "-"


class _Parser:
    def __init__(self, lines: list[_Line]) -> None:
        self.lines = lines
        self.i = 0

    def block(self) -> Any:
        """The mapping or sequence starting at the current line, at that line's indentation."""
        line = self.lines[self.i]
        if _is_item(line):
            return self.sequence(line.indent)
        return self.mapping(line.indent)

    def _child(self, parent: _Line, tag: str) -> Any:
        """The block nested under ``parent`` (deeper, or a sequence at the same indent)."""
        if self.i < len(self.lines):
            nxt = self.lines[self.i]
            if nxt.indent > parent.indent or (nxt.indent == parent.indent and _is_item(nxt) and tag == ""):
                value = self.block()
                if tag:
                    if not isinstance(value, Mapping):
                        raise YamlSubsetError(parent.number, f"tag !!{tag} on a non-mapping")
                    value.tag = tag
                return value
        if tag:
            raise YamlSubsetError(parent.number, f"tag !!{tag} with no mapping under it")
        return None

    def _block(self, indent: int, *, items: bool) -> Iterator[_Line]:
        """The lines of the block at ``indent`` from the current one: sequence items (``- ...``)
        when ``items``, else mapping entries; it ends at a shallower line or one of the other kind.
        The caller moves :attr:`i` past each line it takes."""
        while self.i < len(self.lines):
            line = self.lines[self.i]
            if line.indent < indent:
                return
            if line.indent > indent:
                raise YamlSubsetError(line.number, "unexpected indentation")
            if _is_item(line) != items:
                return
            yield line

    def mapping(self, indent: int) -> Mapping:
        out = Mapping()
        for line in self._block(indent, items=False):
            key, rest = _split_key(line)
            if key in out:
                raise YamlSubsetError(line.number, f"duplicate key {key!r}")
            self.i += 1
            tag = ""
            if rest.startswith("!!"):
                tag, _, rest = rest[2:].partition(" ")
                rest = rest.strip()
                if not tag or rest:
                    raise YamlSubsetError(line.number, "a tag must stand alone before a nested mapping")
            out[key] = self._child(line, tag) if rest == "" else _value(rest, line.number)
        return out

    def sequence(self, indent: int) -> list[Any]:
        out: list[Any] = []
        for line in self._block(indent, items=True):
            self.i += 1
            rest = line.text[1:].strip()
            if rest == "":
                out.append(self._child(_Line(line.number, line.indent, "-"), ""))
            else:
                out.append(_value(rest, line.number))
        return out


def parse(text: str) -> Mapping:
    """Parse ``text`` into nested :class:`Mapping`, lists and scalars.

    Raises
    ------
    YamlSubsetError
        The text is empty, not a mapping at the top, or outside the supported subset.
    """
    lines = _lines(text.removeprefix("\ufeff"))  # a byte-order mark some editors write
    if not lines:
        raise YamlSubsetError(0, "the file is empty")
    if lines[0].indent != 0:
        raise YamlSubsetError(lines[0].number, "the document must start at column 1")
    parser = _Parser(lines)
    if _is_item(lines[0]):
        raise YamlSubsetError(lines[0].number, "the document must be a mapping, not a sequence")
    root = parser.mapping(0)
    if parser.i < len(lines):
        line = lines[parser.i]
        raise YamlSubsetError(line.number, f"unexpected {line.text!r}")
    return root
