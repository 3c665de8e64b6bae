"""The policy-learning experiment (python -m drema.experiment, docs/experiment.md) in its quick
mode: the whole pipeline — expert demos, scan, build, imagination, invariant augmentations,
feature caches, both policies trained under every condition, closed-loop evaluation in and out
of distribution, the report and the chart — runs and produces results (what they are is the
full experiment's business, not CI's). A cell removed and recomputed gives the same numbers
(fixed seeds, also by worker processes: --jobs), and a rerun recomputes nothing."""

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
    # Two worker processes (--jobs 2) recompute removed cells with the same numbers.
    removed = sorted((out / "cells").glob("condition=[ab]__*policy=heatmap*.json"))
    assert len(removed) == 2, removed
    expected = [numbers(json.loads(p.read_text())["result"]) for p in removed]
    for p in removed:
        p.unlink()
    parallel = run(out, "--jobs", "2")
    assert parallel.returncode == 0, parallel.stdout[-3000:] + parallel.stderr[-3000:]
    assert "2 cells on 2 worker processes" in parallel.stdout, parallel.stdout
    assert [numbers(json.loads(p.read_text())["result"]) for p in removed] == expected
    assert not list((out / "cells").glob(".cell-*"))
    # Other settings in the same folder are refused, not mixed in.
    other = run(out, "--seeds", "3", "--steps", "7")
    assert other.returncode != 0 and "other settings" in other.stderr


def test_the_quick_experiment_runs_with_pybullet_as_reality(tmp_path):
    """`--reality pybullet`: demos and the scan recorded in PyBullet as ROS 2 bags and
    imported, the world built from them alone, the cells evaluated closed-loop in PyBullet;
    the expert's ceiling measured on the same test scenes."""
    out = tmp_path / "results"
    run = subprocess.run(
        [sys.executable, "-m", "drema.experiment", "--quick", "--reality", "pybullet",
         "--tasks", "place_cube", "--out", str(out)],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    summary = json.loads((out / "results.json").read_text())
    assert summary["reality"] == "pybullet"
    assert {(r["policy"], r["condition"]) for r in summary["rows"]} >= {
        ("heatmap", c) for c in "abcd"
    }
    # The scripted expert solves PyBullet's test scenes, also through the action coding
    # (measured: every one of 8 per task and placement).
    ceiling = summary["ceiling"]["place_cube"]
    for k in ("expert_ood", "expert_coded_ood", "expert_id", "expert_coded_id"):
        assert ceiling[k]["successes"] == ceiling[k]["episodes"] > 0, (k, ceiling[k])
    # The world drema built from PyBullet's scan holds the task's objects where PyBullet put
    # them (its cubes within 4 mm; measured 2-3 mm: the fitted table and closed bottoms).
    import drema.tasks

    manifest = json.loads((out / "place_cube/worlds/000000/world.json").read_text())
    assert manifest["robot"]["description"]["name"] == "Franka Panda (pybullet_data)"
    found = {o["name"]: o["pose"]["position"] for o in manifest["objects"]}
    inst = drema.tasks.instance("place_cube", 0, 0, "id")
    for o in inst["objects"]:
        assert o["name"] in found, (o["name"], sorted(found))
        if o["name"].endswith("_cube"):
            err = sum((a - b) ** 2 for a, b in zip(found[o["name"]], o["pose"][:3, 3])) ** 0.5
            assert err < 0.004, (o["name"], err)
    assert "(pybullet reality)" in (out / "report.md").read_text()


def test_the_training_rule_gives_every_condition_the_same_passes_within_its_bounds():
    from drema.experiment import Settings, training_steps

    fixed = Settings(tasks=["slide_block"])
    assert [training_steps(fixed, n) for n in (16, 708, 10_000)] == [600, 600, 600]
    rule = Settings(tasks=["slide_block"], epochs=30, steps=600, max_steps=4000)
    # (a)'s 16 samples get the floor; (c)'s 708 get 30 passes; a huge set is capped.
    assert [training_steps(rule, n) for n in (16, 708, 10_000)] == [600, 1328, 4000]
