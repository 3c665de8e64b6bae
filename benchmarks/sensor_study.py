"""Tables of the sensor study (docs/quality.md) from the reports benchmarks/sensor_study.sh
wrote: python benchmarks/sensor_study.py OUT."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

TASKS = ["slide_block", "place_cube", "pick_cup", "put_in_box"]
SENSORS = ["clean", "depth", "hand-eye", "colour", "segmenter", "no-masks", "realistic"]


def mean(v):
    return sum(v) / len(v) if v else float("nan")


def quality_row(root: Path, tag: str, sensor: str) -> str | None:
    pos, cham, psnr, missed, spurious, n = [], [], [], 0, 0, 0
    for t in TASKS:
        f = root / f"{tag}_{sensor}_{t}.json"
        if not f.is_file() or f.stat().st_size == 0:
            return None
        (r,) = json.loads(f.read_text())
        for o in r["report"]["objects"]:
            n += 1
            e = o["position_error"]
            if e is None or not math.isfinite(e):
                missed += 1
                continue
            pos.append(e * 1e3)
            cham.append(o["chamfer"] * 1e3)
        spurious += len(r["report"].get("spurious", []))
        psnr += [c["psnr"] for c in r["report"]["cameras"]]
    return (
        f"| {sensor} | {mean(pos):.2f} | {max(pos):.2f} | {mean(cham):.2f} | {missed} of {n} "
        f"| {spurious} | {mean(psnr):.1f} |"
    )


def main() -> None:
    root = Path(sys.argv[1])
    head = (
        "| sensor | position error, mean (mm) | max (mm) | Chamfer, mean (mm) | objects missed "
        "| spurious objects | PSNR at the policy cameras (dB) |\n|---|---|---|---|---|---|---|"
    )
    for tag in ["orbit", "wrist"]:
        rows = [r for s in SENSORS if (r := quality_row(root, tag, s))]
        if rows:
            print(f"\n{tag} scans\n\n{head}")
            print("\n".join(rows))
    rows = []
    for s in SENSORS:
        f = root / f"fidelity_{s}.json"
        if not f.is_file():
            continue
        rs = json.loads(f.read_text())
        c = sum(r["candidates"] for r in rs)
        a = sum(r["accepted"] for r in rs)
        ok = sum(r["succeeded"] for r in rs)
        per = ", ".join(f"{r['task']} {r['accepted']}/{r['candidates']}" for r in rs)
        accepted = f"{a} ({100 * a / max(c, 1):.0f} %)"
        succeeded = f"{ok} ({100 * ok / max(a, 1):.0f} %)"
        rows.append(f"| {s} | {c} | {accepted} | {succeeded} | {per} |")
    if rows:
        print("\nfidelity\n")
        print(
            "| sensor | candidates | accepted in the world model | succeed in reality "
            "| per task (accepted/candidates) |"
        )
        print("|---|---|---|---|---|")
        print("\n".join(rows))


if __name__ == "__main__":
    main()
