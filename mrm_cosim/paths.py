"""Output paths checked before any work starts, and atomic writes that leave no ``.part`` behind.

A command that computes for minutes and then cannot write its result loses the result; so every
output path is checked first (:func:`check_output`): a file where a folder is expected or the
reverse, a parent that is a file, a folder that cannot be written (read-only, ``/proc``, no
permission). The check *probes* the nearest existing folder by creating and removing a file
there, because permission bits alone lie (``root`` passes ``os.access`` on read-only mounts and
on ``/proc``). Missing parent folders are not an error: the writers create them, as a user
expects.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any


class OutputPathError(ValueError):
    """An output path that cannot be written; the message is one line naming it."""


def _show(p: Path | str) -> str:
    s = str(p)
    return s if s.isprintable() else repr(s)


def _probe(folder: Path) -> str | None:
    """None when a file can be created in ``folder`` (then removed again), else the reason."""
    try:
        fd, name = tempfile.mkstemp(prefix=".mrm-cosim-probe-", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(name)
    return None


def check_output(path: str | Path, *, kind: str, what: str = "output") -> Path:
    """Check that ``path`` can be written as a ``kind`` (``"file"`` or ``"folder"``).

    Parameters
    ----------
    path
        The output path as the user gave it.
    kind
        ``"file"``: a file written atomically (a ``.part`` next to it, then renamed);
        ``"folder"``: a folder that files are written into.
    what
        How the message names the path (an option, e.g. ``"--json"``).

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    OutputPathError
        One line naming the path and what is wrong with it.
    """
    p = Path(path)
    name = f"{what} {_show(p)}"
    if not str(path):
        raise OutputPathError(f"{what}: empty path")
    if kind == "file":
        if p.is_dir():
            raise OutputPathError(f"{name}: is a folder, expected a file name")
        if p.exists() and not p.is_file():
            raise OutputPathError(f"{name}: exists and is not a regular file")
        if p.name in ("", ".", ".."):
            raise OutputPathError(f"{name}: names a folder, expected a file name")
        start = p.parent
    elif kind == "folder":
        if p.exists() and not p.is_dir():
            raise OutputPathError(f"{name}: is a file, expected a folder")
        start = p
    else:  # pragma: no cover - a programming error
        raise ValueError(f"kind {kind!r}")
    # the nearest existing ancestor must be a folder we can create files (and folders) in
    anc = start if str(start) else Path(".")
    while not anc.exists() and not anc.is_symlink():
        if anc.parent == anc:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise OutputPathError(f"{name}: its parent {_show(anc)} is a file, not a folder")
    why = _probe(anc)
    if why is not None:
        raise OutputPathError(f"{name}: cannot write in folder {_show(anc)} ({why})")
    return p


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one existing file (an output must not overwrite an input)."""
    try:
        return Path(a).exists() and Path(b).exists() and os.path.samefile(a, b)
    except OSError:
        return False


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` through ``path.part`` and a rename; creates missing parent
    folders. On any failure the ``.part`` file is removed and the old ``path`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python values and every non-finite float as
    ``None``, so that ``json.dumps(..., allow_nan=False)`` writes strict JSON (RFC 8259 has no
    NaN or Infinity; Python's default ``NaN`` token breaks other parsers)."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    try:
        v = float(obj)
    except (TypeError, ValueError):
        return str(obj)
    return v if math.isfinite(v) else None


def dumps_strict(obj: Any) -> str:
    """Strict JSON text of ``obj`` (see :func:`jsonable`), indented, ending in a newline."""
    return json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n"
