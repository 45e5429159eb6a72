"""Reading tab-separated text data files (TRC, MOT, STO) the same tolerant way.

Files from different tools differ in line endings (LF, CRLF, lone CR), encoding (UTF-8 with or
without a byte-order mark, Latin-1 from older Windows tools), and padding (numbers right-aligned
with spaces, trailing tabs). These helpers absorb those differences so that the readers only see
lines and fields; every field keeps the 1-based line number it came from for error messages.
"""

from __future__ import annotations

import math
from pathlib import Path

from casmocap.errors import FileFormatError


def read_lines(path: str | Path) -> list[str]:
    """The lines of a text file without their line endings (LF, CRLF and CR all accepted).

    Raises:
        FileFormatError: the file cannot be read or is empty.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file: {exc.strerror or exc}") from None
    if not raw.strip():
        raise FileFormatError(path, "the file is empty", line=1)
    if b"\x00" in raw:
        raise FileFormatError(path, "the file holds binary data, not text", line=None)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def split_fields(line: str) -> list[str]:
    """Fields of a data line: split on tabs when there are any, else on runs of spaces.

    Each field is stripped of surrounding spaces; empty fields are kept (a blank field is data).
    """
    if "\t" in line:
        return [field.strip() for field in line.split("\t")]
    return line.split()


def is_blank(line: str) -> bool:
    """True for a line holding only spaces and tabs."""
    return not line.strip()


def parse_number(text: str, path: str | Path, line: int, what: str) -> float:
    """A finite number or NaN from a field (``'NaN'``, ``'nan'``, ``'1.5E-01'``, ``'  NaN'``...).

    Args:
        text: the field, already stripped.
        path: file, line, what: for the error message (``what`` names the column).

    Raises:
        FileFormatError: not a number, or infinite.
    """
    try:
        if "_" in text:  # Python's float() accepts '1_000'; data files never mean that
            raise ValueError
        value = float(text)
    except ValueError:
        raise FileFormatError(
            path, f"{what}: {text!r} is not a number; fix or blank the field", line=line
        ) from None
    if math.isinf(value):
        raise FileFormatError(
            path, f"{what}: {text!r} is infinite; write NaN or leave it blank if missing", line=line
        )
    return value
