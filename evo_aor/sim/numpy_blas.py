"""numpy's own BLAS matrix-vector product, callable from numba.

numba's `np.dot` calls scipy's BLAS; numpy calls the OpenBLAS its wheel bundles. The two libraries pick
their kernels by CPU and version, so on some machines (seen with AVX-512: numpy's OpenBLAS 0.3.23 against
scipy's 0.3.30) they sum a product in different orders. The lean step's compiled code must sum as robosuite's
numpy code does, so it calls numpy's library, found among the libraries this process has loaded, with the
arguments numpy's `dot` passes for a matrix times a vector.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numba
import numpy as np
from llvmlite import binding
from numba import types

GEMV_SYMBOL = "evo_aor_numpy_cblas_dgemv"
# numpy's wheels ship a 64-bit-integer OpenBLAS with suffixed names (1.x: cblas_dgemv64_, 2.x scipy-openblas:
# scipy_cblas_dgemv64_); the integer arguments below are 64-bit accordingly.
_CANDIDATES = ("cblas_dgemv64_", "scipy_cblas_dgemv64_")
_ROW_MAJOR, _COL_MAJOR, _NO_TRANS = 101, 102, 111


def _loaded_blas_libraries() -> list[str]:
    """Paths of the loaded shared libraries that numpy's wheel bundles for BLAS (Linux's /proc maps)."""
    maps = Path("/proc/self/maps")
    if not maps.exists():
        return []
    paths = {line.split()[-1] for line in maps.read_text().splitlines() if ".so" in line}
    return sorted(p for p in paths if "blas" in Path(p).name.lower() and "numpy" in p)


def find_numpy_gemv() -> str | None:
    """Register numpy's cblas_dgemv under GEMV_SYMBOL for compiled code; the library's path, or None."""
    for path in _loaded_blas_libraries():
        library = ctypes.CDLL(path)  # the handle of the copy numpy loaded: dlopen counts, it does not reload
        for name in _CANDIDATES:
            function = getattr(library, name, None)
            if function is not None:
                binding.add_symbol(GEMV_SYMBOL, ctypes.cast(function, ctypes.c_void_p).value)
                return path
    return None


_cblas_dgemv = types.ExternalFunction(
    GEMV_SYMBOL,
    types.void(
        types.intc, types.intc, types.int64, types.int64, types.float64, types.uintp, types.int64,
        types.uintp, types.int64, types.float64, types.uintp, types.int64,
    ),
)  # fmt: skip


@numba.njit(cache=True)
def numpy_dot(matrix, vector):
    """`np.dot(matrix, vector)` as numpy takes it, for a C- or F-contiguous matrix and a contiguous vector:
    row-major with the row length as leading dimension, or column-major with the column length."""
    rows, columns = matrix.shape
    if not (matrix.flags.c_contiguous or matrix.flags.f_contiguous) or not vector.flags.c_contiguous:
        raise ValueError("numpy_dot takes a contiguous matrix and vector")
    out = np.empty(rows)
    if matrix.flags.c_contiguous:
        order, leading = _ROW_MAJOR, max(columns, 1)
    else:
        order, leading = _COL_MAJOR, max(rows, 1)
    _cblas_dgemv(
        order, _NO_TRANS, rows, columns, 1.0, matrix.ctypes.data, leading, vector.ctypes.data, 1, 0.0,
        out.ctypes.data, 1,
    )  # fmt: skip
    return out


NUMPY_BLAS = find_numpy_gemv()
