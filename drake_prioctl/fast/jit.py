"""The JIT behind the compiled controller kernels: numba with an on-disk cache, or numpy.

The kernels (`hierarchy_kernel`, `observer_kernel`) are plain Python functions of arrays,
compiled by numba (``njit(cache=True)``) the first time they are called. The compiled code is
kept on disk, so the compile (seconds) happens once per machine and later processes load it in a
fraction of a second. Where it goes:

1. ``$NUMBA_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/drake-prioctl/numba`` (by default
   ``~/.cache/drake-prioctl/numba``);
2. if that folder cannot be written, a per-user folder in the temporary directory.

``DRAKE_PRIOCTL_JIT=0`` forces the numpy path (the reference implementation). Without numba, or
when a kernel fails to compile, the numpy path is used too, after one warning. Both paths give the
same results (the tests compare them to 1e-10); only the speed differs.

The settings are made before numba is imported, as numba reads them at import.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path

__all__ = ["cache_dir", "enabled", "first_call", "njit"]

ENV_SWITCH = "DRAKE_PRIOCTL_JIT"
# After this long in a first call, the call is compiling (a cache load is far quicker): say so.
NOTICE_AFTER = 0.5  # [s]
COMPILE_SECONDS = 10  # the "~N s" of the notice: a little above both kernels' compile time


def _writable(folder: Path) -> bool:
    """Whether files can be created in `folder` (created when missing)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder):
            pass
        return True
    except OSError:
        return False


def choose_cache_dir(environ=os.environ) -> Path:
    """The folder for numba's cache: $NUMBA_CACHE_DIR, else the per-user cache folder, whichever
    is asked for, if it is writable; else a per-user folder in the temporary directory."""
    if environ.get("NUMBA_CACHE_DIR"):
        wanted = Path(environ["NUMBA_CACHE_DIR"]).expanduser()
    else:
        base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        wanted = Path(base).expanduser() / "drake-prioctl" / "numba"
    if _writable(wanted):
        return wanted
    user = os.getuid() if hasattr(os, "getuid") else os.getlogin()
    fallback = Path(tempfile.gettempdir()) / f"drake-prioctl-numba-{user}"
    if _writable(fallback):
        return fallback
    return Path(tempfile.mkdtemp(prefix="drake-prioctl-numba-"))


def _setup():
    """(numba or None, cache folder or None, why numba is not used or "")."""
    if os.environ.get(ENV_SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
        return None, None, f"{ENV_SWITCH}=0"
    folder = choose_cache_dir()
    os.environ["NUMBA_CACHE_DIR"] = str(folder)  # read by numba when it is imported
    try:
        import numba
    except Exception as e:  # missing, or broken against this numpy
        return None, None, f"numba could not be imported ({type(e).__name__}: {e})"
    numba.config.CACHE_DIR = str(folder)  # in case numba was imported before us
    return numba, folder, ""


_numba, _cache_dir, _disabled_because = _setup()
if _numba is None and not _disabled_because.startswith(ENV_SWITCH):
    warnings.warn(
        f"drake-prioctl: the compiled controller kernels are off ({_disabled_because}); using "
        f"the numpy path (same results, slower). Install numba, or set {ENV_SWITCH}=0 to "
        "silence this",
        RuntimeWarning,
        stacklevel=2,
    )
_lock = threading.Lock()
_noticed = False


def enabled() -> bool:
    """Whether the kernels run compiled (numba present, not disabled, nothing failed)."""
    return _numba is not None


def cache_dir() -> Path | None:
    """The folder of numba's on-disk cache, None when the JIT is off."""
    return _cache_dir


def disabled_because() -> str:
    """Why the numpy path is used ("" when the JIT is on)."""
    return _disabled_because


def njit(fn: Callable) -> Callable:
    """`fn` compiled lazily by numba with the on-disk cache; `fn` itself when the JIT is off."""
    if _numba is None:
        return fn
    return _numba.njit(cache=True, nogil=True)(fn)


def disable(reason: str) -> None:
    """Use the numpy path from now on in this process, with one warning saying why."""
    global _numba, _disabled_because
    if _numba is None:
        return
    _numba, _disabled_because = None, reason
    warnings.warn(
        f"drake-prioctl: the compiled controller kernels are off ({reason}); using the numpy "
        "path (same results, slower)",
        RuntimeWarning,
        stacklevel=3,
    )


def _notice() -> None:
    global _noticed
    if not _noticed:
        _noticed = True
        print(
            f"drake-prioctl: compiling the controller kernels (once per machine, "
            f"~{COMPILE_SECONDS} s; cache in {_cache_dir})...",
            file=sys.stderr,
            flush=True,
        )


def first_call(name: str, call: Callable[[], object]) -> bool:
    """Run `call`, the first call of kernel `name`, which compiles it or loads it from the cache.

    Says so on stderr (once per process) when it takes long enough to be a compile. Returns True
    when it worked; otherwise turns the JIT off with one warning and returns False, so the caller
    takes the numpy path.
    """
    if _numba is None:
        return False
    with _lock:
        timer = threading.Timer(NOTICE_AFTER, _notice)
        timer.daemon = True
        timer.start()
        start = time.perf_counter()
        try:
            call()
        except Exception as e:  # a numba typing/lowering error, or LLVM missing
            disable(f"compiling {name} failed: {type(e).__name__}: {str(e).splitlines()[0]}")
            return False
        finally:
            timer.cancel()
        if _noticed and time.perf_counter() - start > NOTICE_AFTER:
            print(
                f"drake-prioctl: {name} compiled in {time.perf_counter() - start:.1f} s",
                file=sys.stderr,
                flush=True,
            )
        return True
