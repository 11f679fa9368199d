"""Output files that never destroy inputs: paths checked before any work, writes that land whole.

check() runs before generating: an output that is one of the inputs (or another output) is
refused, and so is a path that cannot be written (a folder, a path under a plain file, a
read-only place), in well under a second. atomic_write() writes beside the target and renames
into place, so a failed or interrupted write (a full disk) leaves the old file as it was.
"""
import contextlib
import os
import tempfile

from .errors import InputError


def _resolved(path):
    return os.path.normcase(os.path.realpath(os.path.abspath(os.fspath(path))))


def _writable_place(path, what):
    """Raise InputError unless `path` can be created or replaced as a file."""
    p = os.path.abspath(os.fspath(path))
    if os.path.isdir(p):
        raise InputError(f"{what} {path}: is a folder; give a file name")
    parent = os.path.dirname(p)
    probe = parent
    while not os.path.exists(probe):     # the nearest existing ancestor must be a writable folder
        up = os.path.dirname(probe)
        if up == probe:
            break
        probe = up
    if not os.path.isdir(probe):
        raise InputError(f"{what} {path}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{what} {path}: cannot write in {probe} (permission denied)")
    if os.path.exists(p) and not os.access(p, os.W_OK):
        raise InputError(f"{what} {path}: the file exists and is read-only")


def check(outputs, inputs):
    """outputs: [(what, path)] to be written; inputs: [path] read. Raises InputError naming the clash."""
    seen = {}
    ins = {_resolved(p): p for p in inputs if p}
    for what, path in outputs:
        if not path:
            continue
        r = _resolved(path)
        if r in ins:
            raise InputError(f"{what} {path} is an input ({ins[r]}); refusing to overwrite it")
        if r in seen:
            raise InputError(f"{what} {path} is also the {seen[r]}; give each output its own path")
        seen[r] = what
        _writable_place(path, what)


def _mode_for(path):
    """The old file's permissions, else what a plain open() would give (mkstemp makes 0600)."""
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


@contextlib.contextmanager
def atomic_write(path, mode="w", encoding="utf-8", makedirs=False):
    """Open a temporary file beside `path` for writing; on success it replaces `path`, on any
    failure it is removed and `path` is untouched. makedirs: create the missing folders first."""
    path = os.path.abspath(os.fspath(path))
    folder = os.path.dirname(path)
    if makedirs:
        os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": encoding})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _mode_for(path))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
