"""BLAS ``dgemmt`` against ``dgemm`` in the OpenBLAS that MUMPS uses.

MUMPS's symmetric (LDL^T) factorisation updates the lower triangle of each
front's Schur complement with ``dgemmt`` (``C := C - A B``, triangle only) when
it is built with ``GEMMT_AVAILABLE``, as in the ``dolfinx-solver-real`` wheel
(``libpetsc`` imports ``dgemmt_``).  ``dgemmt`` does half of ``dgemm``'s work on
the full square, so it should take about half its time.  This script times both,
single-threaded, on the shapes of typical fronts (``n x n`` update of rank
``k``), in the OpenBLAS the wheel loads, and writes ``results/gemmt.json``::

    python benchmarks/bench_gemmt.py

The upstream report is OpenMathLib/OpenBLAS issue 4921 ("Very poor gemmt
performance compared to gemm and syrk", open): OpenBLAS computes ``gemmt``
without its ``gemm`` kernels.  There is no MUMPS run-time setting that avoids
``dgemmt``; a MUMPS built without ``-DGEMMT_AVAILABLE`` calls ``dgemm`` on the
block instead.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import common
import numpy as np

#: ``(n, k)``: an ``n x n`` triangle updated by an ``n x k`` times ``k x n`` product.
SHAPES = ((100, 32), (200, 64), (400, 96), (800, 128), (1500, 200))


def openblas() -> ctypes.CDLL:
    """The OpenBLAS that PETSc (and so MUMPS) is linked with."""
    import dolfinx_solver  # noqa: F401  (loads the wheel's libraries first)
    from petsc4py import PETSc  # noqa: F401

    lib_dir = Path(dolfinx_solver.__file__).parent / "lib"
    candidates = sorted(lib_dir.glob("libopenblas*.so*"))
    if not candidates:
        raise SystemExit(f"no libopenblas in {lib_dir}: not the dolfinx-solver-real wheel")
    lib = ctypes.CDLL(str(candidates[0]))
    lib.openblas_get_config.restype = ctypes.c_char_p
    return lib


def best_seconds(lib: ctypes.CDLL, routine: str, n: int, k: int, repeats: int) -> float:
    """Fastest of ``repeats`` calls of ``dgemmt`` (lower) or ``dgemm``, ``C -= A B``."""
    rng = np.random.default_rng(0)
    a = np.asfortranarray(rng.random((n, k)))
    b = np.asfortranarray(rng.random((k, n)))
    c = np.asfortranarray(rng.random((n, n)))
    alpha, beta = ctypes.c_double(-1.0), ctypes.c_double(1.0)
    nn, kk = ctypes.c_int(n), ctypes.c_int(k)
    no, lower = ctypes.c_char_p(b"N"), ctypes.c_char_p(b"L")

    def ptr(x):
        return x.ctypes.data_as(ctypes.c_void_p)

    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        if routine == "dgemmt":
            lib.dgemmt_(lower, no, no, ctypes.byref(nn), ctypes.byref(kk), ctypes.byref(alpha),
                        ptr(a), ctypes.byref(nn), ptr(b), ctypes.byref(kk), ctypes.byref(beta),
                        ptr(c), ctypes.byref(nn))  # fmt: skip
        else:
            lib.dgemm_(no, no, ctypes.byref(nn), ctypes.byref(nn), ctypes.byref(kk),
                       ctypes.byref(alpha), ptr(a), ctypes.byref(nn), ptr(b), ctypes.byref(kk),
                       ctypes.byref(beta), ptr(c), ctypes.byref(nn))  # fmt: skip
        best = min(best, time.perf_counter() - t)
    return float(best)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=20, help="calls per routine and shape")
    p.add_argument("--out", default=None, help="JSON file (default results/gemmt.json)")
    args = p.parse_args()
    lib = openblas()
    config = lib.openblas_get_config().decode()
    rows = []
    for n, k in SHAPES:
        t_gemmt = best_seconds(lib, "dgemmt", n, k, args.repeats)
        t_gemm = best_seconds(lib, "dgemm", n, k, args.repeats)
        rows.append(
            {
                "n": n,
                "k": k,
                "dgemmt_s": t_gemmt,
                "dgemm_s": t_gemm,
                "ratio": t_gemmt / t_gemm,
                # dgemmt's flops are half of dgemm's: 1.0 would be as fast per flop
                "per_flop_ratio": 2.0 * t_gemmt / t_gemm,
            }
        )
    common.table(
        rows,
        [
            ("n", "n", "d"),
            ("k", "k", "d"),
            ("dgemmt_s", "dgemmt s", ".2e"),
            ("dgemm_s", "dgemm s (full)", ".2e"),
            ("ratio", "time ratio", ".2f"),
            ("per_flop_ratio", "per flop", ".2f"),
        ],
    )
    print(config)
    common.write_json(
        args.out or common.RESULTS / "gemmt.json",
        {
            "benchmark": "gemmt",
            "openblas": config,
            "threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "machine": common.machine_info(),
            "rows": rows,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
