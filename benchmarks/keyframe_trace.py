"""A trained policy's keyframes beside the scripted expert's, episode by episode, closed-loop.

    python benchmarks/keyframe_trace.py \\
        --checkpoint results/place_cube/checkpoints/c_heatmap_1.pt \\
        --task place_cube --seed 11000 --episodes 4 --placement ood

Runs the checkpoint in a reality (drema.reality) on the test scenes from ``--seed`` and prints,
for every keyframe, the policy's answer (TCP position in metres, roll/pitch/yaw in degrees,
gripper-open and ignore-collisions flags) and the expert's keyframe of the same scene, then
each episode's outcome and the task's reason for a failure. This is how the yaw drift of
docs/experiment.md ("More levers") was found. Seeds: the experiment evaluates training seed s
from 10 000 + 1 000·s.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch
from drema.eval import load_policy
from drema.heatmap import quaternion_to_euler
from drema.reality import REALITIES, reality_of
from drema.tasks import VARIATIONS, instance
from drema.torch import matrix_to_quaternion


def describe(key: dict[str, Any]) -> str:
    m = np.asarray(key["t_world_tcp"], dtype=np.float64)
    q = torch.as_tensor(np.asarray(matrix_to_quaternion(m[:3, :3]), dtype=np.float32))
    roll, pitch, yaw = np.degrees(quaternion_to_euler(q[None])[0].numpy())
    return (
        f"p=({m[0, 3]:.3f}, {m[1, 3]:.3f}, {m[2, 3]:.3f}) rpy=({roll:.0f}, {pitch:.0f}, "
        f"{yaw:.0f}) open={int(key['gripper_open'])} "
        f"ignore={int(key.get('ignore_collisions', False))}"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="a drema.train checkpoint")
    p.add_argument("--task", required=True, choices=sorted(VARIATIONS))
    p.add_argument("--seed", type=int, default=10_000, help="the first test scene's seed")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--placement", default="ood", choices=("id", "ood"))
    p.add_argument("--reality", default="reference", choices=REALITIES)
    p.add_argument("--max-keyframes", type=int, default=8)
    a = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(a.checkpoint)
    episode = -1
    expert: list[dict[str, Any]] = []

    def traced(observation: dict[str, Any]) -> dict[str, Any] | None:
        nonlocal episode, expert
        k = observation["keyframe_index"]
        if k == 0:
            episode += 1
            variation = episode % VARIATIONS[a.task]
            inst = instance(a.task, variation, a.seed + episode, a.placement)
            expert = inst["expert"]
            print(f"episode {a.seed + episode} (variation {variation}): {inst['instruction']}")
        out = policy(observation)
        assert out is not None
        print(f"  k{k} policy {describe(out)}")
        print(f"     expert {describe(expert[k]) if k < len(expert) else '(done)'}")
        return out

    reality = reality_of(a.reality, policy.config["image_size"][0])
    r = reality.evaluate(
        traced, a.task, a.episodes, a.seed, a.placement, a.max_keyframes,
        policy.config["image_size"][0],
    )  # fmt: skip
    for o in r["outcomes"]:
        print(f"{o['seed']}: {'success' if o['success'] else 'failure: ' + str(o['reason'])}")


if __name__ == "__main__":
    main()
