"""A CasADi Function evaluated into preallocated NumPy arrays.

CasADi's generic call converts every argument and result to a DM and back, which costs more than
evaluating a small Function; its buffer API evaluates in place. Used on every per-frame hot path
(the fast path's iterations, the frame records' model markers). One buffer is one evaluation at a
time: an object holding one is not to be shared between threads.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray


class BufferedFunction:
    """A CasADi Function evaluated into preallocated NumPy arrays (CasADi's buffer API)."""

    def __init__(self, f: ca.Function):
        self.function = f
        self._buffer, self._eval = f.buffer()
        self.inputs = [np.zeros(f.numel_in(i)) for i in range(f.n_in())]
        for i, arr in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(arr))  # type: ignore[call-arg,arg-type]
        self.outputs = []
        for i in range(f.n_out()):
            rows, cols = f.size_out(i)
            out = np.zeros(rows * cols)
            self._buffer.set_res(i, memoryview(out))  # type: ignore[call-arg,arg-type]
            self.outputs.append((out, rows, cols))

    def __call__(self, *args: NDArray) -> list[NDArray]:
        for buf, value in zip(self.inputs, args):
            buf[:] = value
        self._eval()
        res = []
        for out, rows, cols in self.outputs:
            res.append(out.reshape(cols, rows).T.copy())  # (rows, cols); CasADi is column-major
        return res
