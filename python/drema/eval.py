"""Closed-loop evaluation of a trained keyframe policy in the reference tasks:
``python -m drema.eval --checkpoint policy.pt --task slide_block``.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import numpy as np
import torch

import drema.tasks
from drema.heatmap import HeatmapPolicy, TopDownGrid, top_down
from drema.torch import observation_features, quaternion_to_matrix
from drema.train import KeyframePolicy


class CheckpointPolicy:
    """A checkpoint of :mod:`drema.train` as a :func:`drema.tasks.evaluate` policy."""

    def __init__(self, checkpoint: str | os.PathLike[str]) -> None:
        data = torch.load(os.fspath(checkpoint), map_location="cpu", weights_only=False)
        self.config: dict[str, Any] = data["config"]
        self.kind = self.config.get("policy", "cnn")
        self.grid = TopDownGrid()
        self.model: torch.nn.Module
        if self.kind == "heatmap":
            self.model = HeatmapPolicy(self.config["state_dim"], self.grid)
        else:
            self.model = KeyframePolicy(len(self.config["cameras"]), self.config["state_dim"])
        self.model.load_state_dict(data["model"])
        self.model.eval()
        self.gripper_open = 1.0

    def __call__(self, observation: dict[str, Any]) -> dict[str, Any] | None:
        if observation["keyframe_index"] == 0:
            self.gripper_open = 1.0
        rgb, depth, points = observation_features(observation["cameras"], self.config["cameras"], 0)
        names = observation["joint_names"]
        joints = [
            observation["joint_positions"][names.index(n)] for n in self.config["joint_names"]
        ]
        state = np.array(joints + [self.gripper_open], dtype=np.float32)
        with torch.no_grad():
            if self.kind == "heatmap":
                grid_input = top_down(
                    torch.from_numpy(rgb)[None], torch.from_numpy(points)[None], self.grid
                )
                out = self.model.act(grid_input, torch.from_numpy(state)[None])[0].numpy()
                # act() gives 0/1 flags; as logits they are ±1.
                out[7:] = out[7:] * 2 - 1
            else:
                out = self.model(
                    torch.from_numpy(rgb)[None],
                    torch.from_numpy(depth)[None],
                    torch.from_numpy(points)[None],
                    torch.from_numpy(state)[None],
                )[0].numpy()
        self.gripper_open = float(out[7] > 0)
        return {
            "t_world_tcp": quaternion_to_matrix(out[3:7], out[:3]),
            "gripper_open": bool(out[7] > 0),
            "ignore_collisions": bool(out[8] > 0),
        }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m drema.eval", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--task", required=True, choices=drema.tasks.TASKS)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument(
        "--seed", type=int, default=1000, help="first seed (default 1000: not the training demos')"
    )
    p.add_argument("--placement", default="id", choices=["id", "ood"])
    p.add_argument("--max-keyframes", type=int, default=8)
    a = p.parse_args(argv)
    policy = CheckpointPolicy(a.checkpoint)
    size = policy.config["image_size"][0]
    result = drema.tasks.evaluate(
        policy, a.task, a.episodes, a.seed, a.placement, a.max_keyframes, size
    )
    for o in result["outcomes"]:
        print(
            f"seed {o['seed']}: {'solved' if o['success'] else 'failed'} "
            f"({o['keyframes']} keyframes)"
        )
    print(f"{a.task}: success rate {100 * result['success_rate']:.1f} % over {a.episodes} episodes")


if __name__ == "__main__":
    main()
