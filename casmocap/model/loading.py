"""Load a model from a specification: a .osim file or the built-in human.

Specifications: ``path/to/model.osim``; ``human`` or ``human:HEIGHT`` (height in metres, e.g.
``human:1.80``) for the built-in full-body model.
"""

from __future__ import annotations

from pathlib import Path

from casmocap.errors import CasmocapError
from casmocap.model.model import Model


def load_model(spec: str | Path) -> Model:
    """Model from a file path or a built-in name.

    Raises:
        CasmocapError: unknown specification or file type.
    """
    text = str(spec)
    if text == "human" or text.startswith("human:"):
        from casmocap.model.human import human

        if ":" in text:
            try:
                height = float(text.split(":", 1)[1])
            except ValueError:
                raise CasmocapError(f"'{text}': give the height in metres, e.g. human:1.80") from None
            return human(height=height)
        return human()
    path = Path(text)
    if not path.is_file():
        raise CasmocapError(f"{path}: no such model file; give an existing .osim or 'human[:HEIGHT]'")
    if path.suffix.lower() == ".osim":
        from casmocap.model.osim import load_osim

        return load_osim(path)
    raise CasmocapError(
        f"{path}: unknown model type '{path.suffix}'; give an OpenSim .osim file or 'human[:HEIGHT]'"
    )
