"""Experiment results that survive being cut off: one JSON file per cell (task, condition,
seed, ...), written atomically when the cell is done, so a rerun skips what is finished and
never recomputes it; and the Wilson score interval for success rates.

Used by the policy-learning experiment of issue [12]; nothing here knows about policies.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def wilson_interval(
    successes: int, trials: int, z: float = 1.959963984540054
) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % for the default ``z``): ``(low, high)``
    in 0–1; ``(0, 1)`` for no trials."""
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"{successes} successes of {trials} trials")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / (1 + z2 / trials)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


_SAFE = re.compile(r"[^A-Za-z0-9_.=-]+")


class CellStore:
    """A folder of finished cells: ``<root>/<key>.json`` with the cell's key fields and its
    result. A cell is written to a temporary file in the folder and renamed into place, so a
    run killed mid-write leaves no half-written cell; opening the store removes such leftovers
    (``clean=False``: it does not — for a worker process beside the one that opened it first,
    whose files in flight must stay).
    """

    def __init__(self, root: str | os.PathLike[str], clean: bool = True) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        if clean:
            for leftover in self.root.glob(".cell-*.tmp"):
                leftover.unlink(missing_ok=True)

    @staticmethod
    def key(**fields: Any) -> str:
        """The file stem of a cell: its fields in name order, ``name=value`` joined by ``__``."""
        if not fields:
            raise ValueError("a cell needs at least one key field")
        return "__".join(f"{k}={_SAFE.sub('-', str(fields[k]))}" for k in sorted(fields))

    def path(self, **fields: Any) -> Path:
        return self.root / f"{self.key(**fields)}.json"

    def get(self, **fields: Any) -> dict[str, Any] | None:
        """The finished cell's result, or None."""
        p = self.path(**fields)
        if not p.is_file():
            return None
        return json.loads(p.read_text())["result"]

    def put(self, result: dict[str, Any], **fields: Any) -> None:
        """Writes a finished cell atomically (its key fields are stored beside the result)."""
        text = json.dumps({"cell": fields, "result": result}, indent=1, sort_keys=True)
        fd, tmp = tempfile.mkstemp(prefix=".cell-", suffix=".tmp", dir=self.root)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path(**fields))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def run(self, compute: Callable[[], dict[str, Any]], **fields: Any) -> dict[str, Any]:
        """The cell's stored result, or ``compute()``'s, stored first."""
        done = self.get(**fields)
        if done is not None:
            return done
        result = compute()
        self.put(result, **fields)
        return result

    def cells(self) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
        """Every finished cell as ``(fields, result)``, in file-name order."""
        for p in sorted(self.root.glob("*.json")):
            data = json.loads(p.read_text())
            yield data["cell"], data["result"]


__all__ = ["wilson_interval", "CellStore"]
