"""Closed-loop evaluation of a trained keyframe policy in the reference tasks:
``python -m drema.eval --checkpoint policy.pt --task slide_block``.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import numpy as np
import torch
from torch import nn

import drema.tasks
from drema.features import camera_images, conditioning
from drema.heatmap import HeatmapPolicy, TopDownGrid, top_down
from drema.torch import observation_features, quaternion_to_matrix
from drema.train import make_policy


class ModelPolicy:
    """A trained policy (:func:`drema.train.make_policy`) as a :func:`drema.tasks.evaluate`
    policy: the observation goes through the same features as training
    (:mod:`drema.features`); ``config`` is a checkpoint's (cameras, joint names)."""

    def __init__(self, model: nn.Module, config: dict[str, Any]) -> None:
        self.model = model.eval()
        self.config = config
        self.gripper_open = 1.0

    def __call__(self, observation: dict[str, Any]) -> dict[str, Any] | None:
        k = observation["keyframe_index"]
        if k == 0:
            self.gripper_open = 1.0
        rgb, depth, points = (
            torch.from_numpy(a)[None]
            for a in observation_features(observation["cameras"], self.config["cameras"], 0)
        )
        names = observation["joint_names"]
        joints = [
            observation["joint_positions"][names.index(n)] for n in self.config["joint_names"]
        ]
        state = torch.tensor([joints + [self.gripper_open]], dtype=torch.float32)
        cond = conditioning(state, torch.tensor([k]), [observation["instruction"]])
        with torch.no_grad():
            if isinstance(self.model, HeatmapPolicy):
                x = top_down(rgb, points, self.model.grid).half().float()
            else:
                x = camera_images(rgb, depth, points).half().float()
            out = self.model.act(x, cond)[0].numpy().astype(np.float64)
        self.gripper_open = float(out[7] > 0.5)
        return {
            "t_world_tcp": quaternion_to_matrix(out[3:7], out[:3]),
            "gripper_open": bool(out[7] > 0.5),
            "ignore_collisions": bool(out[8] > 0.5),
        }


class CheckpointPolicy(ModelPolicy):
    """A checkpoint of :mod:`drema.train` as a :func:`drema.tasks.evaluate` policy."""

    def __init__(self, checkpoint: str | os.PathLike[str]) -> None:
        data = torch.load(os.fspath(checkpoint), map_location="cpu", weights_only=False)
        config: dict[str, Any] = data["config"]
        grid = TopDownGrid(**config.get("grid", {}))
        model = make_policy(
            config.get("policy", "cnn"),
            len(config["cameras"]),
            config["state_dim"],
            grid,
            config.get("width"),
        )
        model.load_state_dict(data["model"])
        super().__init__(model, config)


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
