"""Shared fixtures: run drema's Rust fixtures and CLI from the workspace being tested."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pybullet_data
import pytest

ROOT = Path(__file__).resolve().parents[2]
# pybullet_data's robots (files drema did not write) and the xArm's flags for drema-cli: its
# description (docs/examples), URDF and package root.
PYBULLET_DATA = Path(pybullet_data.getDataPath())
XARM = [
    "--robot",
    str(ROOT / "docs/examples/xarm6/robot.toml"),
    "--robot-urdf",
    str(PYBULLET_DATA / "xarm/xarm6_with_gripper.urdf"),
    "--package-path",
    str(PYBULLET_DATA / "xarm"),
]
sys.path.insert(0, str(ROOT / "docs" / "examples"))


def cargo(*args: str) -> subprocess.CompletedProcess:
    """Run a cargo command in the workspace (reusing the build the Rust tests made)."""
    env = dict(os.environ)
    return subprocess.run(["cargo", *args], cwd=ROOT, env=env, capture_output=True, text=True)


@pytest.fixture(scope="session")
def reference_episode(tmp_path_factory) -> tuple[Path, dict]:
    """The Rust reference episode written by drema, and every value it holds."""
    out = tmp_path_factory.mktemp("reference")
    mcap, expected = out / "reference.mcap", out / "reference.json"
    run = cargo(
        "run",
        "-q",
        "-p",
        "drema-e2e",
        "--example",
        "write_reference_episode",
        "--",
        str(mcap),
        str(expected),
    )
    assert run.returncode == 0, run.stderr
    return mcap, json.loads(expected.read_text())


def dump_with_drema(path: Path) -> dict:
    """Every value drema decodes from ``path``."""
    run = cargo("run", "-q", "-p", "drema-e2e", "--example", "dump_episode", "--", str(path))
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


@pytest.fixture(scope="session", autouse=True)
def drema_cli_binary():
    """The drema-cli of this workspace (a debug build, as `drema_cli` runs it) for the Python
    code that calls it (the PyBullet reality's ROS 2 imports): built once, named in
    DREMA_CLI."""
    run = cargo("build", "-q", "-p", "drema-cli")
    assert run.returncode == 0, run.stderr
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    os.environ["DREMA_CLI"] = str(target / "debug" / "drema-cli")
    yield


def drema_cli(*args: str) -> subprocess.CompletedProcess:
    return cargo("run", "-q", "-p", "drema-cli", "--", *args)


@pytest.fixture(scope="session")
def xarm_task_world(tmp_path_factory):
    """For a task: an xArm scan (72 views, 16 of the robot), two expert demos, the world built
    from the scan and `generate --random 12` on them, in one folder (`scan.mcap`, `demos/`,
    `world/`, `generated/`); made once per session and task."""
    made: dict[str, Path] = {}

    def make(task: str) -> Path:
        if task in made:
            return made[task]
        out = tmp_path_factory.mktemp(f"xarm_{task}")
        for args in (
            ["tasks", "scan", "--task", task, "--out", str(out / "scan.mcap"), "--views", "72",
             "--robot-views", "16", *XARM],
            ["tasks", "record", "--task", task, "--episodes", "2", "--out", str(out / "demos"),
             *XARM],
            ["build", str(out / "scan.mcap"), "-o", str(out / "world"), "--package-path",
             str(PYBULLET_DATA / "xarm")],
            ["generate", "--world", str(out / "world"), "--demos", str(out / "demos"), "--out",
             str(out / "generated"), "--random", "12"],
        ):  # fmt: skip
            run = drema_cli(*args)
            assert run.returncode == 0, run.stderr
            if args[1] == "record":
                assert "wrote 2 of 2" in run.stdout, run.stdout
        made[task] = out
        return out

    return make


def assert_pose(actual: dict, expected: dict, tol: float = 1e-9) -> None:
    """Positions equal; quaternions (x, y, z, w) equal up to sign."""
    for a, e in zip(actual["position"], expected["position"]):
        assert math.isclose(a, e, abs_tol=tol), (actual, expected)
    dot = sum(a * e for a, e in zip(actual["orientation"], expected["orientation"]))
    assert math.isclose(abs(dot), 1.0, abs_tol=tol), (actual, expected)


def assert_close_lists(actual, expected, tol: float) -> None:
    assert len(actual) == len(expected)
    for a, e in zip(actual, expected):
        assert math.isclose(a, e, abs_tol=tol), (a, e)
