"""Guard of numba's on-disk kernel cache (``numba.njit(cache=True)``).

numba keys a cached function on its own source file's timestamp only: a change in a callee
defined in another module, or in a layout constant it compiled in, would silently reuse the
old machine code. :func:`invalidate_stale` keys the caches of a package's kernel modules on
the digest of all the kernel sources instead: when the digest differs from the one stored
next to the cache, the kernel modules' cache files (``<module>.*.nbi`` / ``.nbc``) are
deleted and the new digest is stored.

It must run before any kernel of the package is compiled or loaded: ``app/__init__.py`` calls
it for ``app/core`` and ``sim/physics/__init__.py`` for ``sim/physics`` (a package's
``__init__`` runs before any of its modules), so the pure core itself does no file I/O.

Where the cache lives follows numba's own choice: ``$NUMBA_CACHE_DIR/<dir>_<hash>`` when that
variable is set, else the package's ``__pycache__``. A read-only tree (numba then caches in a
user-wide directory) is left alone.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

STAMP_SUFFIX = ".kernels.sha256"


def sources_digest(files) -> str:
    """SHA-256 over the bytes of ``files`` (in the given order)."""
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).read_bytes())
    return h.hexdigest()


def cache_dirs(package_dir: Path) -> list[Path]:
    """The directories numba caches ``package_dir``'s kernels in: the one of
    ``NUMBA_CACHE_DIR`` (numba's ``_UserProvidedCacheLocator`` naming) when set, else the
    package's ``__pycache__``."""
    package_dir = Path(package_dir).resolve()
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        parent = str(package_dir)
        sub = os.path.basename(parent) + "_" + hashlib.sha1(parent.encode()).hexdigest()
        return [Path(user) / sub]
    return [package_dir / "__pycache__"]


def invalidate_stale(package_dir, sources: tuple[str, ...], kernel_modules: tuple[str, ...], name: str) -> bool:
    """Delete the cached kernels of ``kernel_modules`` (file stems in ``package_dir``) when the
    digest of ``sources`` (file names in ``package_dir``) changed since the last call; store
    the new digest as ``<name>.kernels.sha256``. True when something was flushed. Never
    raises on a missing source or an unwritable cache (numba then compiles as usual)."""
    package_dir = Path(package_dir)
    try:
        digest = sources_digest(package_dir / s for s in sources)
    except OSError:
        return False
    flushed = False
    for cache in cache_dirs(package_dir):
        stamp = cache / (name + STAMP_SUFFIX)
        try:
            if stamp.read_text() == digest:
                continue
        except OSError:
            pass
        try:
            cache.mkdir(parents=True, exist_ok=True)
            for mod in kernel_modules:
                for f in cache.glob(mod + ".*.nb[ic]"):
                    f.unlink(missing_ok=True)
                    flushed = True
            stamp.write_text(digest)
        except OSError:
            pass  # read-only install: numba falls back to its own cache location
    return flushed
