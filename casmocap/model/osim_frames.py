"""Frames of OpenSim 4 documents: component paths, sockets and offset frames.

In an OpenSim 4 model every component has a path: the names of its owners from the model down,
``/bodyset/femur_r``, ``/jointset/knee_r/femur_r_offset``, ``/ground``. Sets directly under the model
are named after their type in lower case (``BodySet`` is ``bodyset``), whatever the file says, as
OpenSim renames them on loading. Property elements (lower-case tags such as ``<frames>``,
``<components>``, ``<objects>``) do not appear in paths.

A socket holds a path to the component it connects to, absolute or relative to the component owning
the socket (``..`` is that component's owner). :class:`FrameResolver` follows sockets to frames and
reduces each frame to the body it is fixed to and its pose in that body: a ``PhysicalOffsetFrame`` is
``translation`` and body-fixed x-y-z ``orientation`` in its parent frame, composed down to a body or
ground.
"""

from __future__ import annotations

import posixpath
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from casmocap.model.elements import GROUND
from casmocap.model.osim_xml import XmlDocument, child_text, floats
from casmocap.spatial import Transform

#: Frame types that are placed by an offset from another frame.
OFFSET_FRAME_TAGS = frozenset({"PhysicalOffsetFrame"})


@dataclass(frozen=True)
class Located:
    """A frame resolved to the body it is fixed to.

    Attributes:
        body: body name, or ``ground``.
        transform_frame_to_body: the frame's pose in that body.
    """

    body: str
    transform_frame_to_body: Transform


def component_paths(model_el: ET.Element) -> dict[str, ET.Element]:
    """Absolute component path -> element for every named component of a model element."""
    paths: dict[str, ET.Element] = {}
    stack: list[tuple[ET.Element, str]] = [(model_el, "")]
    while stack:
        element, path = stack.pop()
        for child in element:
            if not isinstance(child.tag, str):
                continue
            name = child.get("name")
            if element is model_el and child.tag.endswith("Set"):
                name = child.tag.lower()
            elif element is model_el and child.tag == "Ground":
                name = GROUND
            if child.tag[:1].isupper() and name:
                child_path = f"{path}/{name}"
                paths.setdefault(child_path, child)
                stack.append((child, child_path))
            else:
                stack.append((child, path))
    return paths


class FrameResolver:
    """Follows the sockets of one OpenSim 4 model to bodies and offsets."""

    def __init__(self, doc: XmlDocument, model_el: ET.Element):
        self.doc = doc
        self.paths = component_paths(model_el)
        self._path_of = {id(el): p for p, el in self.paths.items()}

    def socket_frame(self, owner: ET.Element, socket: str) -> Located:
        """The frame that the socket property ``socket`` of ``owner`` connects to.

        Raises:
            ModelError: missing socket, or a path naming no component.
            UnsupportedElementError: the component is not a frame casmocap can place.
        """
        target = child_text(owner, socket)
        if not target:
            raise self.doc.model_error(owner, f"missing <{socket}>: name the frame it connects to")
        return self._locate(self.find_component(owner, target, socket), set())

    def find_component(self, owner: ET.Element, target: str, socket: str) -> ET.Element:
        """The component at path ``target``, absolute or relative to ``owner``."""
        base = self._path_of.get(id(owner), "/")
        joined = target if target.startswith("/") else posixpath.join(base, target)
        path = posixpath.normpath(joined)
        if path in self.paths:
            return self.paths[path]
        # early OpenSim 4.0 documents give paths from the model ("../bodyset/pelvis") or bare names
        parts = posixpath.normpath(target).split("/")
        while parts and parts[0] == "..":
            parts.pop(0)
        from_model = "/" + "/".join(parts)
        if target.startswith("..") and from_model in self.paths:
            return self.paths[from_model]
        matches = [el for p, el in self.paths.items() if p.rsplit("/", 1)[-1] == target]
        if len(matches) == 1:
            return matches[0]
        raise self.doc.model_error(
            owner,
            f"<{socket}> '{target}' names no component (looked for '{path}'); give the frame's "
            "path, e.g. /bodyset/pelvis",
            name=owner.get("name"),
        )

    def _locate(self, element: ET.Element, seen: set[int]) -> Located:
        if element.tag == "Ground":
            return Located(GROUND, Transform.identity())
        if element.tag == "Body":
            return Located(element.get("name") or "", Transform.identity())
        if element.tag not in OFFSET_FRAME_TAGS:
            raise self.doc.model_error(
                element,
                f"'{element.tag}' is not a frame casmocap can place "
                "(Ground, Body, PhysicalOffsetFrame)",
                name=element.get("name"),
                unsupported=True,
            )
        if id(element) in seen:
            raise self.doc.model_error(element, "offset frames refer to each other in a cycle")
        seen.add(id(element))
        parent_path = child_text(element, "socket_parent") or ".."
        parent = self._locate(self.find_component(element, parent_path, "socket_parent"), seen)
        zero = (0.0, 0.0, 0.0)
        offset = Transform.from_xyz(
            floats(self.doc, element, "translation", count=3, default=zero),
            floats(self.doc, element, "orientation", count=3, default=zero),
        )
        return Located(parent.body, parent.transform_frame_to_body @ offset)
