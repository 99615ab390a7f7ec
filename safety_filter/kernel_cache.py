"""numba's on-disk kernel cache, kept consistent with the sources it was compiled from.

numba keys each cached kernel on its own source file only: a kernel that calls a kernel of
another file is loaded from the cache unchanged when only the callee's file changed, so an
edited callee runs in one path and its old machine code in another (traced: the fused step kept
a fallback that ``stack_kernel.py`` no longer had, until the cache was cleared by hand).

On import of :mod:`safety_filter` (which :mod:`risk_nav_env` imports too), before any kernel is
loaded, :func:`drop_stale_kernel_caches` compares a fingerprint of every Python source of the
three packages (path, size and modification time) with the one recorded beside the cache at the
last check; when they differ (or none is recorded but cache files exist) it deletes the
packages' cache files (``*.nbi``, ``*.nbc`` in their ``__pycache__`` folders), so every kernel
compiles again once, and records the new fingerprint. Every source counts, not only the
kernels' files: numba also freezes the module-level constants a kernel reads (status codes,
limits imported from other modules) into its machine code. An unchanged tree costs a
directory walk (about 3 ms). What it does not cover: caches kept elsewhere (``NUMBA_CACHE_DIR``
set: clear that folder after editing a kernel) and read-only installs (nothing is written
there, and an installed package's sources do not change).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: The packages whose kernels share numba's cache (kernels of one call others').
PACKAGES = ("safety_filter", "risk_nav_env", "agents")
#: Where the fingerprint of the last check is kept.
STAMP = Path(__file__).parent / "__pycache__" / "kernel-sources.sha256"

_CHECKED = False


def _package_dirs() -> list[Path]:
    root = Path(__file__).resolve().parent.parent
    return [root / name for name in PACKAGES if (root / name / "__init__.py").is_file()]


def sources_fingerprint(dirs: list[Path] | None = None) -> str:
    """sha256 of every ``.py`` file's relative path, size and mtime (ns) under ``dirs``."""
    digest = hashlib.sha256()
    for base in dirs if dirs is not None else _package_dirs():
        for folder, subdirs, files in os.walk(base):
            subdirs[:] = sorted(d for d in subdirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    st = os.stat(path)
                    rel = os.path.relpath(path, base.parent)
                    digest.update(f"{rel}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def cache_files(dirs: list[Path] | None = None) -> list[Path]:
    """The numba cache files (index and data) beside the packages' sources."""
    out: list[Path] = []
    for base in dirs if dirs is not None else _package_dirs():
        for folder, _, files in os.walk(base):
            if os.path.basename(folder) == "__pycache__":
                out += [Path(folder, f) for f in files if f.endswith((".nbi", ".nbc"))]
    return out


def drop_stale_kernel_caches(dirs: list[Path] | None = None, stamp: Path | None = None) -> bool:
    """Delete the kernel caches if any source changed since the last check; True if it did.

    Runs once per process (later calls return False at once) unless ``dirs`` or ``stamp`` are
    given (tests). Never raises: a cache it cannot read or delete is left to numba, which
    recompiles what it cannot load.
    """
    global _CHECKED
    default = dirs is None and stamp is None
    if default:
        if _CHECKED or os.environ.get("NUMBA_CACHE_DIR"):
            return False
        _CHECKED = True
    stamp = STAMP if stamp is None else stamp
    try:
        now = sources_fingerprint(dirs)
        try:
            recorded = stamp.read_text().strip()
        except FileNotFoundError:
            recorded = None
        if recorded == now:
            return False
        stale = cache_files(dirs)
        for path in stale:
            try:
                path.unlink()
            except FileNotFoundError:  # another process deleted it first
                pass
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(now + "\n")
        os.replace(tmp, stamp)
        return bool(stale)
    except OSError:  # a read-only install: nothing to keep consistent here
        return False


__all__ = ["cache_files", "drop_stale_kernel_caches", "sources_fingerprint"]
