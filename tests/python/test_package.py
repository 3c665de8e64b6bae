"""The pip-installed `drema` package: the extension imports and agrees with the CLI."""

from __future__ import annotations

import json

import drema
import pytest
from conftest import drema_cli


def test_extension_metadata():
    assert drema.FORMAT_VERSION == "1.3"
    assert drema.__version__.count(".") == 2
    assert issubclass(drema.FormatError, drema.DremaError)


def test_inspect_matches_the_cli(reference_episode):
    path, expected = reference_episode
    summary = drema.inspect(path)
    cli = drema_cli("inspect", "--json", str(path))
    assert cli.returncode == 0, cli.stderr
    assert summary == json.loads(cli.stdout)
    assert summary["task"] == expected["metadata"]["task"]
    assert [k["index"] for k in summary["keyframes"]] == [0, 1, 2, 3]
    assert {c["name"] for c in summary["cameras"]} == set(expected["cameras"])


def test_bad_file_raises_format_error_naming_it(tmp_path):
    bad = tmp_path / "broken_demo.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(drema.FormatError, match="broken_demo.mcap"):
        drema.inspect(bad)
    with pytest.raises(drema.DremaError, match="No such file"):
        drema.inspect(tmp_path / "absent.mcap")
