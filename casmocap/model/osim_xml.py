"""Reading OpenSim XML documents: elements with line numbers, typed values, located errors.

OpenSim writes models (``.osim``) and tool setups as XML in which a *component* is an element with a
capitalised tag (its type, e.g. ``CustomJoint``) and a ``name`` attribute, and a *property* is an
element with a lower-case tag whose text holds the value (``<range>-1.57 1.57</range>``). Numbers
are separated by spaces; booleans are ``true``/``false``.

:func:`read_xml` parses a file with the standard library's expat parser and remembers the line of
every element, so that every error raised while interpreting the document can name the file, the
line, the element and what to do. Values are read through the small helpers below, which raise
:class:`~casmocap.errors.FileFormatError` for malformed numbers or missing properties.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from xml.parsers import expat

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import FileFormatError, ModelError, UnsupportedElementError

_TRUE = frozenset({"true", "1"})
_FALSE = frozenset({"false", "0"})


@dataclass(frozen=True, eq=False)
class XmlDocument:
    """A parsed XML file and the line of each of its elements.

    Attributes:
        path: the file.
        root: the document element.
        lines: 1-based line of each element's start tag.
    """

    path: Path
    root: ET.Element
    lines: Mapping[ET.Element, int]

    def line(self, element: ET.Element) -> int | None:
        """1-based line of ``element`` in the file, when known."""
        return self.lines.get(element)

    def describe(self, element: ET.Element, *, with_line: bool = True) -> str:
        """``<Tag name='x'> (line n)``: how messages point at an element."""
        name = element.get("name")
        label = f"<{element.tag} name='{name}'>" if name else f"<{element.tag}>"
        line = self.line(element)
        return f"{label} (line {line})" if with_line and line is not None else label

    def model_error(
        self,
        element: ET.Element,
        message: str,
        *,
        name: str | None = None,
        unsupported: bool = False,
    ) -> ModelError:
        """A :class:`ModelError` (or :class:`UnsupportedElementError`) located at ``element``."""
        cls = UnsupportedElementError if unsupported else ModelError
        return cls(f"{self.describe(element)}: {message}", element=name, source=self.path)

    def format_error(self, element: ET.Element, message: str) -> FileFormatError:
        """A :class:`FileFormatError` at the line of ``element``."""
        label = self.describe(element, with_line=False)  # the error itself gives path:line
        return FileFormatError(self.path, f"{label}: {message}", line=self.line(element))


def read_xml(path: str | Path) -> XmlDocument:
    """Parse an XML file, recording the line of every element.

    Text that is not valid UTF-8 (OpenSim files saved by Windows editors sometimes declare UTF-8 but
    hold Latin-1 characters in their credits) is read as Latin-1, as OpenSim's own reader tolerates.

    Raises:
        FileFormatError: no such (readable) file, or not well-formed XML.
    """
    file = Path(path)
    try:
        raw = file.read_bytes()
    except OSError as exc:
        raise FileFormatError(file, f"cannot read: {exc.strerror or exc}; check the path") from None
    try:
        raw.decode("utf-8")
        encoding = None  # as the document declares (UTF-8 by default)
    except UnicodeDecodeError:
        encoding = "ISO-8859-1"
    try:
        root, lines = _parse(raw, encoding)
    except expat.ExpatError as exc:
        raise FileFormatError(file, f"not well-formed XML: {exc}", line=exc.lineno) from None
    except (LookupError, ValueError) as exc:  # an encoding declaration Python does not know
        raise FileFormatError(file, f"cannot decode the XML ({exc}): re-save it as UTF-8", line=1) from None
    return XmlDocument(file, root, lines)


def _parse(raw: bytes, encoding: str | None) -> tuple[ET.Element, dict[ET.Element, int]]:
    builder = ET.TreeBuilder()
    parser = expat.ParserCreate(encoding)
    lines: dict[ET.Element, int] = {}

    def start(tag: str, attributes: dict[str, str]) -> None:
        lines[builder.start(tag, attributes)] = parser.CurrentLineNumber

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    parser.Parse(raw, True)
    return builder.close(), lines


def child_text(element: ET.Element, tag: str) -> str | None:
    """Stripped text of the first child ``tag``, or None when absent."""
    child = element.find(tag)
    if child is None:
        return None
    return (child.text or "").strip()


def child_or_self(element: ET.Element, tag: str) -> ET.Element:
    """The child ``tag`` when present (to point an error at it), else ``element`` itself."""
    child = element.find(tag)
    return element if child is None else child


_INFINITY_WORDS = {"inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}


def parse_floats(doc: XmlDocument, element: ET.Element, text: str) -> NDArray[np.float64]:
    """Space-separated numbers (``inf``, ``nan`` and exponents accepted) of ``element``'s text.

    Python's own literals that are not numbers in an XML file are refused: digit separators
    (``1_0`` would read as 10) and values that overflow to infinity (``1e999``)."""
    out = []
    for token in text.split():
        try:
            if "_" in token:
                raise ValueError(token)
            value = float(token)
        except ValueError:
            raise doc.format_error(element, f"expected numbers, got '{text}'") from None
        if np.isinf(value) and token.lower() not in _INFINITY_WORDS:
            raise doc.format_error(element, f"'{token}' overflows a double (larger than 1.8e308)")
        out.append(value)
    return np.array(out, dtype=float)


def floats(
    doc: XmlDocument,
    element: ET.Element,
    tag: str,
    *,
    count: int | None = None,
    default: tuple[float, ...] | None = None,
    finite: bool = True,
) -> NDArray[np.float64]:
    """Numbers held by the child property ``tag`` of ``element``.

    Args:
        count: required number of values (None: any).
        default: values when the property is absent (None: the property is required).
        finite: refuse infinite values (NaN is always refused).

    Raises:
        FileFormatError: missing property, unparsable or non-finite number, or wrong count.
    """
    child = element.find(tag)
    if child is None:
        if default is None:
            raise doc.format_error(element, f"missing property <{tag}>")
        return np.array(default, dtype=float)
    values = parse_floats(doc, child, (child.text or "").strip())
    if count is not None and values.size != count:
        raise doc.format_error(child, f"<{tag}> needs {count} numbers, got {values.size}")
    if np.isnan(values).any() or (finite and not np.isfinite(values).all()):
        allowed = "finite numbers" if finite else "numbers (not NaN)"
        raise doc.format_error(
            child, f"<{tag}> must hold {allowed}, got '{(child.text or '').strip()}'"
        )
    return values


def number(
    doc: XmlDocument,
    element: ET.Element,
    tag: str,
    *,
    default: float | None = None,
    finite: bool = True,
) -> float:
    """One number held by the child property ``tag``; ``default`` when absent (None: required)."""
    fallback = None if default is None else (default,)
    return float(floats(doc, element, tag, count=1, default=fallback, finite=finite)[0])


def boolean(doc: XmlDocument, element: ET.Element, tag: str, *, default: bool) -> bool:
    """The boolean property ``tag`` (``true``/``false``), ``default`` when absent or empty."""
    text = child_text(element, tag)
    if not text:
        return default
    word = text.lower()
    if word in _TRUE:
        return True
    if word in _FALSE:
        return False
    raise doc.format_error(
        child_or_self(element, tag), f"<{tag}> must be true or false, got '{text}'"
    )


def names(element: ET.Element, tag: str) -> tuple[str, ...]:
    """Space-separated names held by the child property ``tag`` (empty when absent)."""
    text = child_text(element, tag)
    return tuple(text.split()) if text else ()


def components(element: ET.Element) -> list[ET.Element]:
    """Child components of a list property or Set: ``<objects>`` children, else direct children."""
    objects = element.find("objects")
    container = objects if objects is not None else element
    return [c for c in container if isinstance(c.tag, str) and c.tag[:1].isupper()]
