"""A folder for numba's on-disk cache of the compiled kernels, wherever the package lives.

The kernels are compiled with ``numba.njit(cache=True)``; numba refuses to even define such a
function (``cannot cache function ...: no locator available``) when none of its cache folders
is writable: ``NUMBA_CACHE_DIR``, the ``__pycache__`` folder beside the source (not writable
when the package is installed read-only) and the user-wide cache (``$XDG_CACHE_HOME/numba`` or
``~/.cache/numba``, not writable without a writable home). :func:`ensure_cache_dir` checks
these folders the way numba does and, when none is usable, points ``NUMBA_CACHE_DIR`` at a
private folder under the system's temporary directory, so the package imports and runs; the
kernels are then cached there.
"""

from __future__ import annotations

import os
import stat
import sys
import tempfile
from pathlib import Path

#: the folders holding ``njit(cache=True)`` kernels
_KERNEL_DIRS = (Path(__file__).parent, Path(__file__).parent / "extensions")


def _writable(folder: Path) -> bool:
    """True when ``folder`` exists or can be made, and a file can be written in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _user_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def _private_temp_dir() -> Path:
    """``<tmp>/biomassfe-numba-<uid>`` when it is this user's own folder, else a fresh one."""
    tmp = Path(tempfile.gettempdir())
    uid = os.getuid() if hasattr(os, "getuid") else None
    if uid is not None:
        path = tmp / f"biomassfe-numba-{uid}"
        try:
            path.mkdir(mode=0o700, exist_ok=True)
            st = path.lstat()
            if stat.S_ISDIR(st.st_mode) and st.st_uid == uid and _writable(path):
                return path
        except OSError:
            pass
    return Path(tempfile.mkdtemp(prefix="biomassfe-numba-"))


def ensure_cache_dir() -> str | None:
    """Make sure numba can cache the kernels; returns the folder it was pointed at, or None.

    Nothing changes when ``NUMBA_CACHE_DIR`` is writable, when every kernel folder's
    ``__pycache__`` is, or when the user-wide cache is. Otherwise ``NUMBA_CACHE_DIR`` is set
    (and ``numba.config.CACHE_DIR``, if numba is already imported) to a private temporary
    folder. When not even that can be made, nothing changes and numba reports the problem.
    """
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given and _writable(Path(given)):
        return None
    if all(_writable(d / "__pycache__") for d in _KERNEL_DIRS):
        return None
    if _writable(_user_cache_dir()):
        return None
    try:
        folder = str(_private_temp_dir())
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = folder
    numba = sys.modules.get("numba")
    if numba is not None:
        numba.config.CACHE_DIR = folder
    return folder
