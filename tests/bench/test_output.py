"""bench/output.py: a benchmark's --json checked before the run and written whole after it."""

from __future__ import annotations

import argparse
import json
import os
import stat

import pytest

from bench.output import json_out, write_json


def test_the_path_is_checked_when_the_arguments_are_parsed(tmp_path):
    assert json_out(str(tmp_path / "new" / "dir" / "out.json")) == tmp_path / "new" / "dir" / "out.json"
    assert (tmp_path / "new" / "dir").is_dir()   # made now, before minutes of measuring
    with pytest.raises(argparse.ArgumentTypeError, match="is a directory"):
        json_out(str(tmp_path))
    (tmp_path / "file").write_text("")
    with pytest.raises(argparse.ArgumentTypeError, match="cannot use as an output directory"):
        json_out(str(tmp_path / "file" / "out.json"))


def test_the_result_is_written_whole_readable_as_open_would_make_it(tmp_path):
    out = tmp_path / "out.json"
    out.write_text('{"an older": "result"}')
    text = write_json(out, {"p99_ms": 1.5, "rows": [1, 2]})
    assert json.loads(out.read_text()) == json.loads(text) == {"p99_ms": 1.5, "rows": [1, 2]}
    assert out.read_text().endswith("}\n") and list(tmp_path.iterdir()) == [out]   # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask
    assert write_json(None, [1]) == "[\n  1\n]"   # printed only


def test_a_result_that_cannot_be_written_is_a_clear_error(tmp_path):
    gone = tmp_path / "gone"
    gone.mkdir()
    target = json_out(str(gone / "out.json"))
    gone.rmdir()   # the directory went away during the run
    with pytest.raises(SystemExit, match=f"error: cannot write {target}"):
        write_json(target, {})
