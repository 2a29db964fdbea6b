"""Where numba caches the compiled kernels: one folder per version of this package's sources.

Numba's own cache checks only the source file of the function it compiled, not the files of
the functions it calls: after an edit of ``plant/dynamics.py``, ``plant/stepper.step_io`` (in
another file) kept loading its cached machine code, which has the old ``advance`` linked in.
That ran the previous physics without a word, and it was seen here (the FMU's stepper kept the
pre-change kernel's speed). Keying the cache folder on a hash of every source file of the
package makes any edit start a fresh cache; older folders are pruned.

A ``NUMBA_CACHE_DIR`` set by the user is kept as the parent folder.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

_KEEP = 4  # cache folders of other source versions kept (other checkouts, branches)


def source_hash(root: Path | None = None) -> str:
    """A short hash of the contents of every ``.py`` file of the package."""
    root = root or Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def configure() -> Path | None:
    """Point numba's cache at ``<base>/<source hash>``; returns it (None if not writable)."""
    from numba.core import config

    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "mrm_cosim",
        "numba",
    )
    base_dir = Path(base)
    target = base_dir / source_hash()
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # numba falls back to its default locations
    config.CACHE_DIR = str(target)
    _prune(base_dir, target)
    return target


def _is_key(name: str) -> bool:
    """A folder name that :func:`source_hash` makes (only those are pruned: the base may be a
    user's own ``NUMBA_CACHE_DIR``)."""
    return len(name) == 16 and all(c in "0123456789abcdef" for c in name)


def _prune(base: Path, keep: Path) -> None:
    """Remove the oldest cache folders of other source versions beyond :data:`_KEEP`."""
    try:
        others = [d for d in base.iterdir() if d.is_dir() and d != keep and _is_key(d.name)]
        others.sort(key=lambda d: d.stat().st_mtime, reverse=True)
        for d in others[_KEEP:]:
            shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass
