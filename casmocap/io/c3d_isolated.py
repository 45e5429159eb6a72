"""Parse a C3D file in a child process, so that a crash of the native parser cannot take the caller.

Run as ``python -m casmocap.io.c3d_isolated <file.c3d> <out.npz>``: the points are extracted with
:func:`casmocap.io.c3d_points.extract_points` and written to ``out.npz``. Exit status 0 means
success; :data:`EXIT_FORMAT_ERROR` means the file was refused, with the reason as the last line of
stderr. Any other status, or death by a signal, means the parser itself failed.
"""

from __future__ import annotations

import os
import sys

from casmocap.errors import FileFormatError
from casmocap.io.c3d_points import extract_points

EXIT_FORMAT_ERROR = 2
#: the parser ran out of its memory limit
EXIT_MEMORY = 3
#: environment variable carrying the child's address-space limit [bytes]
MEMORY_ENV = "CASMOCAP_C3D_MEMORY_LIMIT"


def main(argv: list[str]) -> int:
    """Extract the points of ``argv[0]`` into the ``.npz`` file ``argv[1]``; return the status."""
    if len(argv) != 2:
        print("usage: python -m casmocap.io.c3d_isolated FILE.c3d OUT.npz", file=sys.stderr)
        return EXIT_FORMAT_ERROR
    source, target = argv
    limit = os.environ.get(MEMORY_ENV)
    if limit:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (int(limit), int(limit)))
    try:
        raw = extract_points(source)
    except FileFormatError as exc:
        print(str(exc).replace("\n", " "), file=sys.stderr)
        return EXIT_FORMAT_ERROR
    except MemoryError:
        print("out of memory", file=sys.stderr)
        return EXIT_MEMORY
    except Exception as exc:  # the native parser's own exceptions (std::bad_alloc, ...)
        text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        if "bad_alloc" in text or "memory" in text.lower():
            print(text, file=sys.stderr)
            return EXIT_MEMORY
        print(f"{source}: the C3D parser failed: {text}", file=sys.stderr)
        return EXIT_FORMAT_ERROR
    raw.save_npz(target)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
