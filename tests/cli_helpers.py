"""Calling `btfdome` in-process from tests: exit code, stdout JSON, and the one-line error contract."""

import json

from pipeline.cli import main

__all__ = ["run", "run_json", "assert_one_line_error"]


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, *argv):
    code, out, err = run(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def assert_one_line_error(capsys, *argv, match):
    """Exit 2, nothing on stdout, one line on stderr containing `match`, no traceback."""
    code, out, err = run(capsys, *argv)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert match in lines[0], lines[0]
    assert "Traceback" not in err and out == ""
