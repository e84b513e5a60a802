"""Where a run's results came from: the software, the source tree, the scenario file; and writing a
small file so that a reader never sees half of it.

Both processes put `provenance(...)` in the header record of their log (docs/FIL.md, "Logs"),
and the summary carries both sides' (auvhil/summary.py), so a result can be traced to the code
and the scenario that produced it. The git commit is read once at the edge (a `git` call in
the source tree); where there is no git or no repository it is None, never an error.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
import subprocess
import tempfile
from pathlib import Path
from typing import Any

SOURCE_DIR = Path(__file__).resolve().parent.parent

LIBRARIES = ("numpy", "casadi", "osqp", "numba", "python-can", "pyserial")
"""The dependencies a result depends on numerically or on the wire, versions recorded."""


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


@functools.cache
def git_state(source_dir: Path = SOURCE_DIR) -> dict[str, Any]:
    """{"commit": 40 hex digits or None, "dirty": bool or None} of the source tree."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(source_dir), *args], capture_output=True, text=True,
                                  timeout=5, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def software() -> dict[str, Any]:
    """The auvhil package's version, Python's, and the libraries' (LIBRARIES)."""
    return {"auvhil": _version("auvhil"), "python": platform.python_version(),
            **{name: _version(name) for name in LIBRARIES}}


def provenance(**extra: Any) -> dict[str, Any]:
    """What every log header carries: software versions and the git state, plus `extra` (the
    side's link, grace periods...)."""
    return {"software": software(), "git": git_state(), **extra}


_UMASK = os.umask(0o022)
os.umask(_UMASK)   # read once, at import (os.umask can only be read by setting it)


def write_atomically(path: str | Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same directory and a rename, so a
    reader polling for the file sees nothing or all of it (the emulator's link file)."""
    target = Path(path)
    fd, temp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)   # as open() would make it: mkstemp's is 0600
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(temp, target)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
