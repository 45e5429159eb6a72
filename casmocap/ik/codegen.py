"""C code generation of CasADi Functions, compiled once and cached on disk.

The cache key is a hash of the generated C source (plus the CasADi version), so any change of the
problem structure produces a new library while an unchanged one is reused across processes. The
library is compiled in a temporary folder and moved into the cache with ``os.replace``, so a
concurrent process sees a complete library or none. Without a C compiler, callers fall back to
CasADi's SX virtual machine with a warning.

Compilation uses ``-Og`` (:data:`CFLAGS`): measured on marker IK, ``-O3`` took about ten times
longer to compile than ``-O1`` for little run-time gain (IK-NOTES), and ``-Og`` compiles the
Gait2392 model's fast-path functions in 1.6 s against 3.9 s at ``-O1`` (``-O0``: 1.0 s) with the
frames as fast as at ``-O1`` (``-O0``: twice the evaluation time; BENCHMARKS.md section 6).
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca

from casmocap.function_cache import cache_root

#: the compiler's options (part of the cache key: a library built with others is not reused)
CFLAGS = ("-Og",)


def default_cache_dir() -> Path:
    """``$CASMOCAP_CACHE/codegen``, default ``~/.cache/casmocap/codegen``; with the cache off
    (``CASMOCAP_CACHE=off``) a folder of this process's, removed at exit."""
    root = cache_root()
    if root is None:
        return _private_dir()
    return root / "codegen"


@functools.lru_cache(maxsize=1)
def _private_dir() -> Path:
    folder = Path(tempfile.mkdtemp(prefix="casmocap-codegen-"))
    atexit.register(shutil.rmtree, folder, True)
    return folder


def _compile(name: str, write_source: Callable[[str], object], directory: Path | None) -> Path | None:
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        warnings.warn("no C compiler found: using CasADi's SX virtual machine", stacklevel=3)
        return None
    directory = directory or default_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            write_source(f"{name}.c")
        finally:
            os.chdir(cwd)
        source_path = Path(tmp, f"{name}.c")
        digest = hashlib.sha256(
            source_path.read_bytes() + ca.CasadiMeta.version().encode() + " ".join(CFLAGS).encode()
        ).hexdigest()[:20]
        lib = directory / f"{name}_{digest}.so"
        if lib.exists():
            return lib
        tmp_lib = Path(tmp, lib.name)
        cmd = [compiler, *CFLAGS, "-fPIC", "-shared", str(source_path), "-o", str(tmp_lib), "-lm"]
        import subprocess  # here: only a compilation needs it (its import is part of every start-up)

        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            warnings.warn(f"C compilation failed ({done.stderr[-400:]}); using the SX VM", stacklevel=3)
            return None
        shutil.move(str(tmp_lib), str(directory / f".{lib.name}.tmp"))
        os.replace(directory / f".{lib.name}.tmp", lib)
    return lib


def compile_nlp(solver: ca.Function, name: str, directory: Path | None = None) -> Path | None:
    """Compile the NLP functions an ``nlpsol`` needs; returns the library to pass to ``nlpsol``."""
    return _compile(name, solver.generate_dependencies, directory)


def compile_function(function: ca.Function, directory: Path | None = None) -> ca.Function:
    """A compiled twin of ``function`` (same name, inputs, outputs), or itself without a compiler."""
    lib = _compile(function.name(), lambda fname: function.generate(fname), directory)
    if lib is None:
        return function
    return ca.external(function.name(), str(lib))
