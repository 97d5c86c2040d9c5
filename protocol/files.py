"""Reading the project's input files safely: one reader that every loader uses.

Scenario and planner configs (TOML), zenoh configs (JSON5), signing keys, mission files and the
Monte Carlo formations file all come through :func:`read_bytes` or :func:`read_text`, so that each
refuses the same hostile files the same way, with one line that names the file:

- anything but a regular file (a directory, a FIFO, a device such as /dev/zero or /dev/null, a
  socket): refused before a byte is read, and a FIFO is opened without blocking, so nothing hangs;
- a file larger than its cap (:data:`MAX_FILE_BYTES` unless the loader says less): refused, and
  never read past the cap, also when it grows while being read;
- text that is not UTF-8 (or UTF-16 with its byte-order mark), or holds a NUL: refused
  (``read_text``);
- documents nested deeper than :data:`MAX_NESTING` (``check_nesting``, after parsing): refused,
  so that no validator or error message recurses without bound.

References
----------
README.md, "Security" (its "Input files").
"""

from __future__ import annotations

import codecs
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MAX_FILE_BYTES",
    "MAX_NESTING",
    "InputFileError",
    "check_nesting",
    "nests_deeper",
    "read_bytes",
    "read_text",
]

MAX_FILE_BYTES = 4 * 1024 * 1024
"""The default cap: far above any scenario, config or mission a fleet needs (a 10-vessel
scenario is about 3 KiB; a QGroundControl plan of 1000 items about 400 KiB)."""

MAX_NESTING = 32
"""Deepest nesting of tables and arrays in a parsed document (our formats need 4)."""

_KIND = {
    stat.S_IFDIR: "a directory",
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_JSON5_SKIPPED = re.compile(
    rb'"(?:[^"\\]|\\.)*"|\'(?:[^\'\\]|\\.)*\'|//[^\n]*|/\*.*?\*/', re.DOTALL
)
_NOT_BRACKET = re.compile(rb"[^\[\]{}]")
_STEPS = bytes.maketrans(b"[]{}", b"\x01\xff\x01\xff")  # +1 and -1 as int8


class InputFileError(ValueError):
    """A file that cannot be used as input; ``reason`` says why without naming the file."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


def read_bytes(path: str | Path, *, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of the regular file at ``path``, at most ``max_bytes``; InputFileError otherwise."""
    try:
        # O_NONBLOCK: opening a FIFO with no writer returns at once (then it is refused below).
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = _KIND.get(stat.S_IFMT(info.st_mode), "not a regular file")
            raise InputFileError(path, f"is {kind}, not a regular file")
        if info.st_size > max_bytes:
            raise InputFileError(
                path, f"is {info.st_size} bytes, more than the {max_bytes} allowed"
            )
        os.set_blocking(fd, True)
        chunks = []
        left = max_bytes + 1
        while left > 0 and (chunk := os.read(fd, min(left, 1 << 20))):
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise InputFileError(path, f"grew past the {max_bytes} bytes allowed while being read")
    return data


def read_text(path: str | Path, *, max_bytes: int = MAX_FILE_BYTES) -> str:
    """The text of the regular file at ``path`` (see :func:`read_bytes`): UTF-8, without the
    byte-order mark some Windows editors put first; UTF-16 after its byte-order mark (what
    Windows PowerShell 5's ``>`` writes)."""
    data = read_bytes(path, max_bytes=max_bytes)
    if data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        try:
            return data.decode("utf-16")  # the mark says which byte order, and is dropped
        except UnicodeDecodeError as exc:
            raise InputFileError(path, f"is not UTF-16 text (byte {exc.start})") from None
    mark = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    nul = data.find(b"\0")
    if nul >= 0:  # valid UTF-8, but no text format of ours has one: UTF-16 with no mark, mostly
        raise InputFileError(
            path, f"is not UTF-8 text (a NUL at byte {nul}: UTF-16 without its mark?)"
        )
    try:
        return data[mark:].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(path, f"is not UTF-8 text (byte {mark + exc.start})") from None


def check_nesting(document: Any, path: str | Path, *, limit: int = MAX_NESTING) -> None:
    """InputFileError if ``document`` (parsed dicts and lists) nests deeper than ``limit``.

    Level by level, without recursion: a flat table is depth 1.
    """
    level = [document] if isinstance(document, dict | list) else []
    depth = 0
    while level:
        depth += 1
        if depth > limit:
            raise InputFileError(path, f"nests tables or arrays more than {limit} deep")
        level = [
            child
            for value in level
            for child in (value.values() if isinstance(value, dict) else value)
            if isinstance(child, dict | list)
        ]


def nests_deeper(text: str | bytes, *, limit: int = MAX_NESTING, json5: bool = False) -> bool:
    """True if the objects and arrays of JSON (or JSON5) ``text`` nest deeper than ``limit``.

    Decided without parsing, so that no parser recurses on it. Brackets inside strings (and JSON5
    comments) do not count; for a malformed text the answer may be off, which only matters for
    texts that the parser then refuses anyway.
    """
    raw = text.encode() if isinstance(text, str) else bytes(text)
    if raw.count(b"[") + raw.count(b"{") <= limit:  # the usual case, at C speed
        return False
    brackets = _NOT_BRACKET.sub(b"", (_JSON5_SKIPPED if json5 else _JSON_STRING).sub(b"", raw))
    steps = np.frombuffer(brackets.translate(_STEPS), dtype=np.int8)
    return bool(steps.size) and int(np.cumsum(steps, dtype=np.int64).max()) > limit
