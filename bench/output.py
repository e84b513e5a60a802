"""A benchmark's JSON result (`--json OUT`): the path checked when the arguments are parsed, so a
run of minutes cannot end in a traceback for a directory it cannot make, and the file written
whole (through a rename) at the end."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from auvhil.provenance import write_atomically
from auvhil.validation import ConfigError, writable_file


def json_out(text: str) -> Path:
    """argparse `type=` of --json: the file's directory made now, a directory refused."""
    try:
        return writable_file(text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def write_json(path: Path | None, doc: Any, default: Callable[[Any], Any] | None = None) -> str:
    """`doc` as indented JSON, also written to `path` when one was given; a path that cannot be
    written is a clear error (exit 1)."""
    text = json.dumps(doc, indent=2, default=default)
    if path is not None:
        try:
            write_atomically(path, text + "\n")
        except OSError as err:
            raise SystemExit(f"error: cannot write {path}: {err.strerror or err}") from None
    return text
