"""On-disk cache of built CasADi Functions (and of parsed models), so that a second run does not
build them again.

Building the symbolic kinematics of a full-body model and the derivatives of a hierarchy takes a
few tenths of a second; loading the serialised Functions takes a fraction of that. Entries are
keyed by a SHA-256 of what determines them: a canonical encoding of the model and hierarchy (every
joint, frame, coupling function, marker offset, task and setting), the CasADi version, and a
fingerprint of casmocap's own source files (a change of the code that builds the Functions
invalidates every entry). A structure holding code (a hierarchy with a Python callable, such as a
custom task or an inequality) is not cached: a function's behaviour cannot be hashed. Entries are written to a temporary file and renamed into place
(``os.replace``), so a concurrent process reads a complete entry or none; an entry that cannot be
read is rebuilt.

Parsed models (:func:`load_or_read`) are kept the same way, pickled, keyed by the file's bytes
and path with the same fingerprints and the Python and NumPy versions: reading an OpenSim model
takes 40-60 ms of every command, unpickling it well under a millisecond. Pickles are only read
from the user's own cache folder, which holds nothing anyone else wrote.

Location: ``$CASMOCAP_CACHE/functions`` (default ``~/.cache/casmocap/functions``); set
``CASMOCAP_CACHE=off`` to disable the cache.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import json
import os
import pickle
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import casadi as ca
import numpy as np

from casmocap.io.atomic import atomic_output

T = TypeVar("T")
_PACKAGE = Path(__file__).resolve().parent


def cache_root() -> Path | None:
    """``$CASMOCAP_CACHE`` (default ``~/.cache/casmocap``); None when the cache is off."""
    base = os.environ.get("CASMOCAP_CACHE")
    if base is not None and base.strip().lower() in ("off", "0", "none", "false"):
        return None
    return Path(base) if base else Path.home() / ".cache" / "casmocap"


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """SHA-256 of every source file of the package (any code change invalidates the cache)."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


class _NotData(Exception):
    """The structure holds something whose meaning cannot be hashed (code, foreign objects)."""


def _feed(digest: Any, obj: Any) -> None:
    """Hash a canonical encoding of ``obj``: equal structures give equal keys whatever their
    identity or sharing (pickle is not canonical: it records shared references)."""
    if obj is None or isinstance(obj, (bool, int, str)):
        digest.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, float):
        digest.update(f"f:{obj.hex()};".encode())
    elif isinstance(obj, enum.Enum):
        digest.update(f"e:{type(obj).__qualname__}.{obj.name};".encode())
    elif isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        digest.update(f"a:{arr.dtype.str}:{arr.shape};".encode())
        digest.update(arr.tobytes())
    elif isinstance(obj, np.generic):
        _feed(digest, obj.item())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        digest.update(f"d:{type(obj).__module__}.{type(obj).__qualname__}(".encode())
        for f in dataclasses.fields(obj):
            digest.update(f"{f.name}=".encode())
            _feed(digest, getattr(obj, f.name))
        digest.update(b");")
    elif isinstance(obj, (tuple, list)):
        digest.update(f"{type(obj).__name__}[{len(obj)}](".encode())
        for item in obj:
            _feed(digest, item)
        digest.update(b");")
    elif isinstance(obj, Mapping):
        digest.update(f"m[{len(obj)}](".encode())
        for k, v in obj.items():
            _feed(digest, k)
            _feed(digest, v)
        digest.update(b");")
    else:  # functions, lambdas, CasADi expressions, anything else: not hashable by meaning
        raise _NotData(type(obj).__qualname__)


def structure_key(*parts: Any) -> str | None:
    """Key of the structure ``parts`` (model, hierarchy, options: dataclasses, containers,
    arrays, numbers, strings, enums); None where they hold code (a user's callable: its
    behaviour cannot be hashed) or any other kind of object."""
    digest = hashlib.sha256()
    try:
        _feed(digest, parts)
    except _NotData:
        return None
    digest.update(ca.CasadiMeta.version().encode())
    digest.update(code_fingerprint().encode())
    return digest.hexdigest()


def load_or_build(
    name: str, key: str | None, build: Callable[[], tuple[list[ca.Function], dict[str, Any]]]
) -> tuple[list[ca.Function], dict[str, Any]]:
    """The Functions (and JSON-able metadata) cached under ``name``/``key``, built if absent."""
    root = cache_root()
    if key is None or root is None:
        return build()
    path = root / "functions" / f"{name}_{key[:32]}.casadi"
    if path.is_file():
        try:
            # CasADi's binary file format: a quarter faster to read than its string encoding
            # (0.059 against 0.077 s for the 6 MB of a full-body model's functions)
            reader = ca.FileDeserializer(str(path))
            functions, meta = reader.unpack(), json.loads(reader.unpack())
            return list(functions), meta
        except Exception:
            pass
    functions, meta = build()

    def write(tmp: Path) -> None:
        writer = ca.FileSerializer(str(tmp))
        writer.pack(functions)
        writer.pack(json.dumps(meta))
        del writer  # flushed and closed

    _store(path, write)
    return functions, meta


def load_or_read(name: str, key: str, read: Callable[[], T]) -> T:
    """The object pickled under ``name``/``key`` (``key``: what determines it, e.g. a digest of a
    file's bytes and path), read by ``read`` and stored if absent or unreadable."""
    root = cache_root()
    if root is None:
        return read()
    digest = hashlib.sha256(key.encode())
    for part in (code_fingerprint(), sys.version, np.__version__):
        digest.update(part.encode())
    path = root / "functions" / f"{name}_{digest.hexdigest()[:32]}.pickle"
    if path.is_file():
        try:
            with path.open("rb") as f:
                return pickle.load(f)  # type: ignore[no-any-return]
        except Exception:
            pass
    value = read()
    try:
        data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # something in it does not pickle: not cached
        return value
    _store(path, lambda tmp: tmp.write_bytes(data))
    return value


def _store(path: Path, write: Callable[[Path], object]) -> None:
    """A cache entry written by ``write`` into a temporary file renamed into place
    (:func:`casmocap.io.atomic.atomic_output`); nothing on OSError (a read-only home or a full
    disk: the run goes on without the cache)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path) as tmp:
            write(tmp)
    except OSError:
        pass
