"""Mutated input files: only typed errors, no crash, no hang, no untyped exception.

A seeded mutator changes shared files the way damaged or hand-edited files are damaged (a byte
flipped, a range deleted, a line duplicated or dropped, the file cut short, a number replaced by
something that is not one); every reader must then either read the file or raise a
:class:`casmocap.errors.CasmocapError` naming the file, within a few seconds. C3D files are
parsed in the isolated child process (a native crash is the case that isolation turns into a
typed error). The CI run takes a few hundred cases per format; ``pytest -m slow`` takes more.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from casmocap.errors import CasmocapError

TOKENS = [b"nan", b"1e999", b"-", b"\t\t", b"1_0", b"inf", b"", b"\x00", b"\xff\xfe", b"NaN NaN", b"1e-400",
          b"<", b"</", b"9" * 30, b"-0", b"=", b"\n\n", b"e5"]
CASES = int(os.environ.get("CASMOCAP_FUZZ_CASES", "200"))


def _mutate(data: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        kind = int(rng.integers(0, 6))
        n = len(b)
        if n == 0:
            break
        at = int(rng.integers(0, n))
        if kind == 0:  # flip a byte
            b[at] = int(rng.integers(0, 256))
        elif kind == 1:  # delete a range
            del b[at: at + int(rng.integers(1, 64))]
        elif kind == 2:  # cut the file short
            del b[at:]
        elif kind == 3:  # insert a token
            b[at:at] = TOKENS[int(rng.integers(0, len(TOKENS)))]
        elif kind == 4:  # duplicate or drop a line
            lines = bytes(b).split(b"\n")
            k = int(rng.integers(0, len(lines)))
            if rng.random() < 0.5:
                lines.insert(k, lines[k])
            else:
                del lines[k]
            b = bytearray(b"\n".join(lines))
        else:  # replace a number-looking token
            text = bytes(b)
            digits = [i for i in range(max(0, at - 200), min(n, at + 200)) if 48 <= text[i] <= 57]
            if digits:
                i = digits[int(rng.integers(0, len(digits)))]
                b[i: i + 1] = TOKENS[int(rng.integers(0, len(TOKENS)))]
    return bytes(b)


def _run(reader, source, suffix, tmp_path, cases, seed, limit_s=10.0):
    data = source.read_bytes()
    rng = np.random.default_rng(seed)
    outcomes = {"read": 0, "refused": 0}
    for k in range(cases):
        path = tmp_path / f"m{k}{suffix}"
        path.write_bytes(_mutate(data, rng))
        t = time.perf_counter()
        try:
            reader(path)
            outcomes["read"] += 1
        except CasmocapError as exc:
            assert str(path.name) in str(exc) or str(path) in str(exc), f"error does not name the file: {exc}"
            outcomes["refused"] += 1
        except Exception as exc:  # any other exception is the failure this test looks for
            pytest.fail(f"case {k} of {source.name}: untyped {type(exc).__name__}: {exc}")
        assert time.perf_counter() - t < limit_s, f"case {k} of {source.name} took {time.perf_counter() - t:.1f} s"
        path.unlink()
    return outcomes


@pytest.mark.parametrize("name", ["osim-core-c3d/test_walking.trc", "osim-gait2392-walk/subject01_walk1.trc"])
def test_mutated_trc_files(data_dir, tmp_path, name):
    from casmocap.io import read_markers

    out = _run(read_markers, data_dir / name, ".trc", tmp_path, CASES, seed=1)
    assert out["refused"] > 0  # the mutations do damage


def test_mutated_mot_files(data_dir, tmp_path):
    from casmocap.io import read_motion

    source = next((data_dir / "opensim46-reference").rglob("*.mot"))
    out = _run(read_motion, source, ".mot", tmp_path, CASES, seed=2)
    assert out["refused"] > 0


def test_mutated_osim_files(data_dir, tmp_path):
    from casmocap.model.osim import load_osim

    out = _run(load_osim, data_dir / "osim-gait2392-walk" / "subject01_simbody.osim", ".osim", tmp_path,
               max(CASES // 4, 20), seed=3)
    assert out["refused"] > 0


def test_mutated_c3d_files_isolated(data_dir, tmp_path):
    from casmocap.io import read_markers

    out = _run(lambda p: read_markers(p, isolate=True), data_dir / "osim-core-c3d" / "test_walking.c3d", ".c3d",
               tmp_path, max(CASES // 10, 10), seed=4, limit_s=60.0)
    assert out["refused"] + out["read"] == max(CASES // 10, 10)


#: cases of the long run per file (CASMOCAP_FUZZ_LONG_CASES for the TRC and MOT files,
#: CASMOCAP_FUZZ_LONG_C3D for the C3D file, whose isolated parse costs about 0.35 s each,
#: CASMOCAP_FUZZ_LONG_OSIM for the model, a third of the TRC count unless given)
LONG_TEXT = int(os.environ.get("CASMOCAP_FUZZ_LONG_CASES", "3000"))
LONG_C3D = int(os.environ.get("CASMOCAP_FUZZ_LONG_C3D", "1000"))
LONG_OSIM = int(os.environ.get("CASMOCAP_FUZZ_LONG_OSIM", str(max(LONG_TEXT // 3, 1))))


@pytest.mark.slow
@pytest.mark.parametrize("name, suffix, cases", [
    ("osim-core-c3d/test_walking.trc", ".trc", LONG_TEXT),
    ("osim-gait2392-walk/subject01_walk1.trc", ".trc", LONG_TEXT),
    ("osim-core-c3d/test_walking.c3d", ".c3d", LONG_C3D),
    ("osim-gait2392-walk/subject01_simbody.osim", ".osim", LONG_OSIM),
    ("opensim46-reference/osim-gait2392-walk/subject01_walk1_ik_opensim46.mot", ".mot", LONG_TEXT),
])
def test_mutated_files_long_run(data_dir, tmp_path, name, suffix, cases):
    from casmocap.io import read_markers, read_motion
    from casmocap.model.osim import load_osim

    reader = {".trc": read_markers, ".c3d": lambda p: read_markers(p, isolate=True), ".osim": load_osim,
              ".mot": read_motion}[suffix]
    out = _run(reader, data_dir / name, suffix, tmp_path, cases, seed=11, limit_s=60.0)
    print(name, out)


@pytest.mark.slow
def test_a_c3d_that_sets_the_parser_spinning_is_refused_soon(data_dir, tmp_path):
    """Case 4345 of the long run (seed 11) keeps ezc3d busy for over a minute: the isolated
    parse refuses it with a typed error naming the file once its time limit (10 s plus 5 s per
    MB) has passed, not after a minute."""
    from casmocap.errors import FileFormatError
    from casmocap.io import read_markers
    from casmocap.io.c3d import isolation_limits

    source = data_dir / "osim-core-c3d" / "test_walking.c3d"
    data = source.read_bytes()
    rng = np.random.default_rng(11)
    for _ in range(4345):
        _mutate(data, rng)
    path = tmp_path / "m4345.c3d"
    path.write_bytes(_mutate(data, rng))
    limit = isolation_limits(path)[1]
    assert limit < 15.0
    t = time.perf_counter()
    with pytest.raises(FileFormatError, match="did not finish") as info:
        read_markers(path, isolate=True)
    assert str(path) in str(info.value)
    assert time.perf_counter() - t < limit + 5.0
