"""Resumable experiment cells and Wilson intervals (drema.results)."""

from __future__ import annotations

import json

import pytest
from drema.results import CellStore, wilson_interval

Z = 1.959963984540054


def test_wilson_bounds_are_the_roots_of_the_score_equation():
    # Wilson's interval is {p : (p̂ − p)² ≤ z² p (1 − p) / n}: its ends solve the equality.
    for k, n in [(0, 50), (8, 50), (25, 50), (49, 50), (50, 50), (3, 7)]:
        low, high = wilson_interval(k, n)
        phat = k / n
        assert low <= phat <= high
        for p in (low, high):
            assert (phat - p) ** 2 == pytest.approx(Z * Z * p * (1 - p) / n, abs=1e-12)
    assert wilson_interval(0, 50)[0] == 0.0 and wilson_interval(50, 50)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 3)


def test_a_finished_cell_is_never_recomputed_and_a_killed_write_leaves_nothing(tmp_path):
    store = CellStore(tmp_path / "results")
    calls = []

    def compute():
        calls.append(1)
        return {"successes": 12, "episodes": 50}

    cell = dict(task="slide_block", condition="imagined", seed=1)
    assert store.run(compute, **cell) == {"successes": 12, "episodes": 50}
    assert CellStore(tmp_path / "results").run(compute, **cell)["successes"] == 12
    assert len(calls) == 1
    # A write killed before its rename leaves a temporary file; reopening removes it.
    (tmp_path / "results" / ".cell-abc.tmp").write_text("{half")
    store = CellStore(tmp_path / "results")
    assert not list((tmp_path / "results").glob(".cell-*"))
    assert [(c, r["episodes"]) for c, r in store.cells()] == [(cell, 50)]
    assert json.loads(store.path(**cell).read_text())["cell"] == cell
    # A compute that fails stores nothing.
    with pytest.raises(RuntimeError):
        store.run(lambda: (_ for _ in ()).throw(RuntimeError("boom")), task="x", seed=0)
    assert store.get(task="x", seed=0) is None
    assert store.key(task="a/b c", seed=2) == "seed=2__task=a-b-c"
