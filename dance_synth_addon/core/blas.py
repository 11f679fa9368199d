"""One BLAS thread while a take is computed, so a take's floats do not depend on the machine's
thread count: OpenBLAS splits a product across threads, and each split sums in another order
(measured: one 60 s take 0.37 m apart with 1 and 2 threads). The step is bound by memory
bandwidth, so one thread costs little.

numpy's OpenBLAS is found by its file under numpy's package folder and driven through ctypes
(stdlib only; the same libraries threadpoolctl drives). Where none is found (another BLAS),
`pinned()` does nothing and `pinned_ok()` says so.

Threads pinned, a take's floats still depend on the kernels OpenBLAS picks for the CPU
(`core_name()`): measured, one 30 s rumba take with the Haswell kernels instead of SkylakeX's
differs from frame 0 by 1e-7 and is another dance by its end (sampling amplifies rounding). The
same seed is the same dance on machines whose OpenBLAS picks the same kernels.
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
_NAME = ("openblas_get_corename64_", "openblas_get_corename", "scipy_openblas_get_corename64_",
         "scipy_openblas_get_corename")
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
    """[(set, get, corename or None)] ctypes functions of every OpenBLAS numpy loaded."""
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
                name = next((x for x in (getattr(lib, n, None) for n in _NAME) if x is not None), None)
                if name is not None:
                    name.restype = ctypes.c_char_p
                found.append((f, g, name))
        _libs = found
    return _libs


def pinned_ok():
    """True when the BLAS thread count can be pinned here (numpy's OpenBLAS found)."""
    return bool(_find())


def core_name():
    """The kernels numpy's OpenBLAS runs on this CPU ("SkylakeX", "Haswell", ...), or "unknown"."""
    names = [n().decode("ascii", "replace") for _, _, n in _find() if n is not None]
    return names[0] if names else "unknown"


@contextlib.contextmanager
def pinned(threads=1):
    """Run the block with `threads` BLAS threads, then restore the previous count."""
    with _lock:
        libs = _find()
        before = [g() for _, g, _ in libs]
        for f, _, _ in libs:
            f(threads)
    try:
        yield
    finally:
        with _lock:
            for (f, _, _), n in zip(libs, before):
                f(n)
