"""What each training lever buys the heatmap policy, on one task of a finished experiment.

    python benchmarks/policy_levers.py --results results-reference --task place_cube \\
        --condition c --variants "600:0:0,2000:0:0,2000:180:0.1,2000:180:0.1:bf16:cosine"

Reads the task's feature caches from a `python -m drema.experiment` folder (original,
augmented, imagined: the experiment's own training sets) and, for each variant
``STEPS:YAW_DEG:SHIFT_M[:FLAG...]``, trains a fresh heatmap policy on the condition's training
set with the experiment's trainer (`drema.train.fit`, batch 16, learning rate 2e-3, the given
training-time augmentation — `drema.heatmap.Augmentation`; the flags: `bf16` for bfloat16
autocast, `cosine` for the cosine learning-rate decay, `joints` for a policy that reads the
joint positions, not only the gripper flag; `previous` for one that reads its previous
keyframe), then runs it closed-loop in the folder's
reality on the experiment's test scenes (seeds from 10 000: the first seed's OOD and ID
episodes). One training seed per variant: a first look at which lever moves what, not a
result with error bars (the experiment's cells are). Prints a Markdown table and appends each
variant's numbers to `levers.jsonl` in the results folder.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from drema.eval import ModelPolicy
from drema.experiment import GRID, Settings, TaskRun
from drema.features import FeatureCache
from drema.heatmap import Augmentation
from drema.reality import reality_of
from drema.results import CellStore, wilson_interval
from drema.train import fit, make_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", required=True, help="a python -m drema.experiment folder")
    p.add_argument("--task", required=True)
    p.add_argument("--condition", default="c", choices=("a", "b", "c", "d"))
    p.add_argument("--variants", default="600:0:0,2000:0:0,2000:180:0.1")
    p.add_argument("--ood-episodes", type=int, default=50)
    p.add_argument("--id-episodes", type=int, default=25)
    p.add_argument("--seed", type=int, default=0, help="the training seed")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    out = Path(a.results)
    stored = json.loads((out / "settings.json").read_text())
    s = Settings(tasks=[a.task], reality=stored.get("reality", "reference"))
    run = TaskRun(out, a.task, s, CellStore(out / "stages"))
    caches = {
        name: FeatureCache.load(str(out / a.task / "cache" / f"{name}.pt"))
        for name in ("original", "augmented", "imagined")
        if (out / a.task / "cache" / f"{name}.pt").is_file()
    }
    run.kinds = {}
    data = run.training_set(a.condition, caches)
    meta = run.meta()
    reality = reality_of(s.reality, s.image_size)
    rows = []
    for variant in a.variants.split(","):
        steps, yaw, shift, *flags = variant.split(":")
        unknown = set(flags) - {"bf16", "cosine", "joints", "previous"}
        if unknown:
            p.error(f"variant {variant!r}: unknown flag {sorted(unknown)[0]!r}")
        torch.manual_seed(a.seed)
        model = make_policy(
            "heatmap", len(meta["cameras"]), len(meta["joint_names"]) + 1, GRID,
            joint_state="joints" in flags, previous_keyframe="previous" in flags,
        )  # fmt: skip
        start = time.time()
        losses = fit(
            model, data, int(steps), 16, 2e-3, a.seed,
            augmentation=Augmentation(float(yaw), float(shift)),
            precision="bfloat16" if "bf16" in flags else "float32",
            schedule="cosine" if "cosine" in flags else "constant",
        )  # fmt: skip
        row = {
            "flags": flags,
            "task": a.task,
            "condition": a.condition,
            "steps": int(steps),
            "augment_yaw": float(yaw),
            "augment_shift": float(shift),
            "samples": len(data),
            "train_s": round(time.time() - start, 1),
            "final_loss": round(sum(losses[-20:]) / len(losses[-20:]), 3),
        }
        policy = ModelPolicy(model, meta)
        for placement, n in (("ood", a.ood_episodes), ("id", a.id_episodes)):
            r = reality.evaluate(
                policy, a.task, n, 10_000 + 1000 * a.seed, placement, meta["max_keyframes"],
                s.image_size,
            )  # fmt: skip
            row[placement] = [sum(o["success"] for o in r["outcomes"]), n]
        rows.append(row)
        with open(out / "levers.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)
    print("\n| steps | augmentation | flags | train | final loss | OOD [95 % CI] | ID [95 % CI] |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        cells = []
        for placement in ("ood", "id"):
            k, n = r[placement]
            lo, hi = wilson_interval(k, n)
            cells.append(f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]")
        aug = (
            f"±{r['augment_yaw']:g}°, ±{r['augment_shift']:g} m"
            if r["augment_yaw"] or r["augment_shift"]
            else "none"
        )
        flags = ", ".join(r["flags"]) or "–"
        print(
            f"| {r['steps']} | {aug} | {flags} | {r['train_s']:.0f} s | {r['final_loss']:.2f} "
            f"| {cells[0]} | {cells[1]} |"
        )


if __name__ == "__main__":
    main()
