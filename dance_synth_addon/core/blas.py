"""One BLAS thread while a take is computed, so a take's floats do not depend on the machine's
thread count: OpenBLAS splits a product across threads, and each split sums in another order
(measured: one 60 s take 0.37 m apart with 1 and 2 threads). The step is bound by memory
bandwidth, so one thread costs little.

numpy's OpenBLAS is found by its file under numpy's package folder and driven through ctypes
(stdlib only; the same libraries threadpoolctl drives). Where none is found (another BLAS),
`pinned()` does nothing and `pinned_ok()` says so.
"""
import contextlib
import ctypes
import glob
import os
import threading

_SET = ("openblas_set_num_threads64_", "openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
        "scipy_openblas_set_num_threads")
_GET = ("openblas_get_num_threads64_", "openblas_get_num_threads", "scipy_openblas_get_num_threads64_",
        "scipy_openblas_get_num_threads")
_libs = None
_lock = threading.RLock()


def _candidates():
    import numpy
    root = os.path.dirname(os.path.abspath(numpy.__file__))
    pats = [os.path.join(root, "..", "numpy.libs", "*openblas*"), os.path.join(root, ".dylibs", "*openblas*"),
            os.path.join(root, "core", "*openblas*"), os.path.join(root, "_core", "*openblas*"),
            os.path.join(root, "..", "scipy_openblas*", "lib", "*openblas*")]
    return sorted({os.path.realpath(p) for pat in pats for p in glob.glob(pat)})


def _find():
    """[(set, get)] ctypes functions of every OpenBLAS numpy loaded."""
    global _libs
    if _libs is None:
        found = []
        for path in _candidates():
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            fs = [getattr(lib, n, None) for n in _SET]
            gs = [getattr(lib, n, None) for n in _GET]
            f = next((x for x in fs if x is not None), None)
            g = next((x for x in gs if x is not None), None)
            if f is not None and g is not None:
                f.argtypes, f.restype, g.restype = [ctypes.c_int], None, ctypes.c_int
                found.append((f, g))
        _libs = found
    return _libs


def pinned_ok():
    """True when the BLAS thread count can be pinned here (numpy's OpenBLAS found)."""
    return bool(_find())


@contextlib.contextmanager
def pinned(threads=1):
    """Run the block with `threads` BLAS threads, then restore the previous count."""
    with _lock:
        libs = _find()
        before = [g() for _, g in libs]
        for f, _ in libs:
            f(threads)
    try:
        yield
    finally:
        with _lock:
            for (f, _), n in zip(libs, before):
                f(n)
