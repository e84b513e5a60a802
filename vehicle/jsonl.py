"""JSON Lines logs that survive kill -9: one JSON object per line, each written with one write().

Both sides' per-cycle logs (host.jsonl, emulator.jsonl; docs/FIL.md, "Logs") use this writer. The
records themselves are plain dicts built by each side's recorder, kept apart from the writer so
another format (MCAP, issue 14) can take the same records. The file is opened unbuffered: every
record reaches the kernel in one write() call when it is written, so a reader after the writer
was killed gets every complete line; the last one may be cut short and is to be skipped
(`read_records` does). Floats are written as Python's repr (shortest round trip), so two identical
runs give byte-identical files; NaN and infinity, which JSON does not have, become null.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from sys import intern
from typing import Any


def strict_json(value: Any) -> Any:
    """`value` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def dumps(record: dict[str, Any]) -> str:
    """One record as compact strict JSON (NaN and infinity as null): a log line, or an MCAP
    JSON message (auvhil/mcap_log.py)."""
    try:
        return json.dumps(record, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return json.dumps(strict_json(record), allow_nan=False, separators=(",", ":"))


class JsonlWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)

    def write(self, record: dict[str, Any]) -> None:
        self.write_line(dumps(record))

    def write_line(self, text: str) -> None:
        """A record `dumps` encoded, as one line."""
        data = (text + "\n").encode()
        while data:
            data = data[os.write(self._fd, data):]

    @property
    def closed(self) -> bool:
        return self._fd < 0

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class JsonlError(ValueError):
    """A log that is not one of ours: a complete line that is no JSON object with a `record`
    kind, named by file and line."""


def _interned(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A record's object with its keys and short strings shared with every other record's: a
    run's log repeats the same few dozen names in every line (measured on a 12 s pool run's two
    logs, 1852 records: 22.4 MB read as json.loads makes them, 13.1 MB so; 159 ms against 141)."""
    return {intern(k): intern(v) if v.__class__ is str and len(v) < 64 else v for k, v in pairs}


_DECODER = json.JSONDecoder(object_pairs_hook=_interned)


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """Every complete record of a JSONL log. A last line cut short (a writer killed in the
    middle of its write) is skipped; any other line that is not a record is a JsonlError naming
    the file and the line. A missing file is FileNotFoundError."""
    records = []
    with open(path, "rb") as f:
        for number, line in enumerate(f, start=1):
            if not line.endswith(b"\n"):
                break
            try:
                record = _DECODER.decode(line.decode())
            except ValueError as err:
                raise JsonlError(f"{path}:{number}: not a JSON record ({err})") from err
            if not isinstance(record, dict) or "record" not in record:
                raise JsonlError(f"{path}:{number}: not a log record (no 'record' kind)")
            records.append(record)
    return records
