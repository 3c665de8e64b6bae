"""The policy-learning experiment (python -m drema.experiment, docs/experiment.md) in its quick
mode: the whole pipeline — expert demos, scan, build, imagination, invariant augmentations,
feature caches, both policies trained under every condition, closed-loop evaluation in and out
of distribution, the report and the chart — runs and produces results (what they are is the
full experiment's business, not CI's). A cell removed and recomputed gives the same numbers
(fixed seeds), and a rerun recomputes nothing."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("torch")
pytest.importorskip("matplotlib")


def run(out, *extra):
    return subprocess.run(
        [sys.executable, "-m", "drema.experiment", "--quick", "--tasks", "slide_block",
         "--out", str(out), *extra],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip


def test_the_quick_experiment_runs_the_whole_pipeline_and_resumes_cell_by_cell(tmp_path):
    out = tmp_path / "results"
    first = run(out)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    summary = json.loads((out / "results.json").read_text())
    cells = {(r["policy"], r["condition"]) for r in summary["rows"]}
    assert cells == {("heatmap", c) for c in "abcd"} | {("cnn", "a")}, cells
    for r in summary["rows"]:
        assert r["task"] == "slide_block" and r["samples"] > 0
        assert r["ood"]["episodes"] == 2 and r["id"]["episodes"] == 1
        assert 0.0 <= r["ood"]["wilson95"][0] <= r["ood"]["rate"] <= r["ood"]["wilson95"][1]
    # Imagined and augmented data were made and read: (c) has more samples than (a).
    samples = {(r["policy"], r["condition"]): r["samples"] for r in summary["rows"]}
    assert samples[("heatmap", "c")] > samples[("heatmap", "a")]
    assert samples[("heatmap", "b")] > samples[("heatmap", "a")]
    stages = {s["stage"] for s in summary["stages"]}
    assert {"record demos", "scan and build", "generate augmented", "cache imagined"} <= stages
    report = (out / "report.md").read_text()
    assert "| slide_block | (c) original + imagined |" in report
    assert (out / "success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # A cut-off run: one cell is missing. The rerun computes only that cell, with the same
    # numbers (fixed seeds), and reuses every stage.
    cell = next((out / "cells").glob("condition=c__*policy=heatmap*.json"))
    before = json.loads(cell.read_text())["result"]
    cell.unlink()
    again = run(out)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert again.stdout.count("cell (") == 1, again.stdout
    assert " done in " not in again.stdout  # no stage was redone
    after = json.loads(cell.read_text())["result"]

    def numbers(result):
        return {k: result[k] for k in ("samples", "final_loss")} | {
            p: {k: v for k, v in result[p].items() if k != "eval_s"} for p in ("ood", "id")
        }

    assert numbers(after) == numbers(before)
    # Other settings in the same folder are refused, not mixed in.
    other = run(out, "--seeds", "3", "--steps", "7")
    assert other.returncode != 0 and "other settings" in other.stderr
