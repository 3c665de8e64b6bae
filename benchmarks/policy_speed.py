"""Training and evaluation speed of the experiment's policies (docs/performance.md).

    python benchmarks/policy_speed.py --results results/ --task slide_block [--steps 60]

Reads the feature caches an experiment run left under ``results/<task>/cache/`` and its
checkpoints under ``results/<task>/checkpoints/``; for each policy (heatmap, cnn) it trains a
fresh model on condition (c)'s training set (original + imagined) for ``--steps`` steps of 16
after 5 warm-up steps and reports samples per second and the time of one epoch; then it runs the
trained checkpoint of condition (c), seed 0, closed-loop on ``--episodes`` out-of-distribution
episodes and reports evaluation episodes per minute (a failing episode runs to the keyframe
limit, so this depends on how good the policy is).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import drema.tasks
import torch
from drema.eval import CheckpointPolicy
from drema.experiment import GRID
from drema.features import FeatureCache
from drema.train import fit, make_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", required=True, help="an experiment's --out folder")
    p.add_argument("--task", default="slide_block")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    root = Path(a.results) / a.task
    cache = FeatureCache.concat(
        [FeatureCache.load(str(root / "cache" / f"{n}.pt")) for n in ("original", "imagined")]
    )
    state_dim = cache.tensors["state"].shape[1]
    cameras = cache.tensors["images"].shape[1]
    out = {"task": a.task, "samples": len(cache), "threads": a.threads}
    for policy in ("heatmap", "cnn"):
        model = make_policy(policy, cameras, state_dim, GRID)
        fit(model, cache, 5, 16)
        start = time.time()
        fit(model, cache, a.steps, 16)
        rate = a.steps * 16 / (time.time() - start)
        checkpoint = root / "checkpoints" / f"c_{policy}_0.pt"
        policy_fn = CheckpointPolicy(checkpoint)
        demos = sorted((root / "demos").glob("*.mcap"))
        limit = max(len(drema.inspect(d)["keyframes"]) for d in demos) + 2
        start = time.time()
        r = drema.tasks.evaluate(policy_fn, a.task, a.episodes, 10_000, "ood", limit, 128)
        minutes = (time.time() - start) / 60
        out[policy] = {
            "samples_per_s": round(rate, 1),
            "epoch_s": round(len(cache) / rate, 1),
            "eval_episodes_per_min": round(a.episodes / minutes, 1),
            "eval_successes": sum(o["success"] for o in r["outcomes"]),
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
