"""Closed-loop evaluation of a trained keyframe policy, and the policy on a live robot:
``python -m drema.eval --checkpoint policy.pt --task slide_block [--reality pybullet]``.

On a robot: ``policy = drema.eval.load_policy("policy.pt")``, then each time the arm has reached
a keyframe, ``keyframe = policy.act(observation)`` (docs/python.md, "A trained policy on a
robot", documents the observation dict) — ``t_world_tcp`` (4×4, the next TCP pose in the world
frame, metres), ``gripper_open``, ``ignore_collisions`` — for your controller to execute.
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
from drema.reality import REALITIES, reality_of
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
        # The last keyframe it answered [1, 9] (zeros before the first): what a policy that
        # reads the previous keyframe gets.
        self.previous = torch.zeros(1, 9)

    def act(self, observation: dict[str, Any]) -> dict[str, Any]:
        """The next keyframe for ``observation``: a dict with ``keyframe_index`` (0 at the
        start of an episode), ``instruction``, ``joint_names`` and ``joint_positions`` [J]
        (rad; finger joints m), optionally ``gripper_open`` (the gripper's state; by default
        the policy's own last command), and ``cameras``: for each camera the checkpoint was
        trained with (``config["cameras"]``), ``rgb`` uint8 [H, W, 3], ``depth`` float32
        [H, W] metres (0 or NaN = none), ``intrinsics`` (fx, fy, cx, cy; pixel centres at
        integers) and ``t_world_camera`` 4×4 (OpenCV optical frame) — each optionally with a
        leading axis of 1, as :func:`drema.tasks.evaluate` passes them. Returns
        ``t_world_tcp`` (4×4, world frame), ``gripper_open`` and ``ignore_collisions``."""
        missing = [c for c in self.config["cameras"] if c not in observation["cameras"]]
        if missing:
            raise KeyError(
                f"the observation lacks camera(s) {', '.join(missing)} the policy was trained "
                f"with ({', '.join(self.config['cameras'])})"
            )
        cameras = {}
        for name in self.config["cameras"]:
            c = observation["cameras"][name]
            get = c.get if isinstance(c, dict) else lambda k, c=c: getattr(c, k)
            cameras[name] = {
                "rgb": _batched(get("rgb"), 3),
                "depth": _batched(get("depth"), 2),
                "intrinsics": _batched(get("intrinsics"), 1).astype(np.float64),
                "t_world_camera": _batched(get("t_world_camera"), 2).astype(np.float64),
            }
        out = self({**observation, "cameras": cameras})
        assert out is not None
        return out

    def __call__(self, observation: dict[str, Any]) -> dict[str, Any] | None:
        k = observation["keyframe_index"]
        if k == 0:
            self.gripper_open = 1.0
            self.previous = torch.zeros(1, 9)
        if observation.get("gripper_open") is not None:
            self.gripper_open = float(bool(observation["gripper_open"]))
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
                action = self.model.act(x, cond, self.previous)
            else:
                x = camera_images(rgb, depth, points).half().float()
                action = self.model.act(x, cond)
        self.previous = action
        out = action[0].numpy().astype(np.float64)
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
            config.get("joint_state", True),
            config.get("previous_keyframe", False),
        )
        model.load_state_dict(data["model"])
        super().__init__(model, config)


def _batched(a: Any, dims: int) -> np.ndarray:
    """``a`` with a leading axis of 1 when it has only ``dims`` axes."""
    a = np.asarray(a)
    return a[None] if a.ndim == dims else a


def load_policy(checkpoint: str | os.PathLike[str]) -> CheckpointPolicy:
    """A checkpoint of :mod:`drema.train` as a policy: ``policy.act(observation)`` on a robot,
    or ``policy`` itself as a :func:`drema.tasks.evaluate` callable."""
    return CheckpointPolicy(checkpoint)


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
    p.add_argument(
        "--reality",
        default="reference",
        choices=REALITIES,
        help="drema's reference suite or PyBullet (drema.reality; default: reference)",
    )
    a = p.parse_args(argv)
    policy = CheckpointPolicy(a.checkpoint)
    size = policy.config["image_size"][0]
    reality = reality_of(a.reality, size)
    result = reality.evaluate(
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
