"""A small keyframe policy and its trainer: ``python -m drema.train --dataset DIR``.

The policy sees each camera's RGB, depth and world-frame points (7 channels) through a shared
small CNN, concatenates the camera features with the proprioceptive state and predicts the next
keyframe: TCP position (metres), quaternion (x, y, z, w), gripper-open and ignore-collisions
logits. It trains on the CPU in minutes on a generated dataset; it is an example to copy and
grow, not a state-of-the-art policy (PerAct, RVT and the like plug into
:class:`drema.torch.KeyframeDataset` the same way).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from drema.heatmap import HeatmapPolicy, TopDownGrid, batch_inputs, encode_action, heatmap_loss
from drema.torch import KeyframeDataset

POLICIES = ("cnn", "heatmap")


class KeyframePolicy(nn.Module):
    """cams × [7, H, W] images + state [S] → action [9] (position, quaternion, two logits)."""

    def __init__(self, cameras: int, state_dim: int, width: int = 32) -> None:
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Conv2d(7, width, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(4),
            nn.Flatten(),
        )
        self.head = nn.Sequential(
            nn.Linear(cameras * width * 16 + state_dim, 256),
            nn.ReLU(),
            nn.Linear(256, 9),
        )

    def forward(
        self, rgb: torch.Tensor, depth: torch.Tensor, points: torch.Tensor, state: torch.Tensor
    ) -> torch.Tensor:
        b, c = rgb.shape[:2]
        x = torch.cat([rgb, depth, points], dim=2).flatten(0, 1)
        features = self.encoder(x).view(b, -1)
        out = self.head(torch.cat([features, state], dim=1))
        quaternion = nn.functional.normalize(out[:, 3:7], dim=1)
        return torch.cat([out[:, :3], quaternion, out[:, 7:]], dim=1)


def loss_fn(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Position MSE (m²·100) + quaternion 1 − |q·q̂| + BCE on gripper and collision flags."""
    position = 100.0 * ((pred[:, :3] - target[:, :3]) ** 2).sum(dim=1).mean()
    rotation = (1.0 - (pred[:, 3:7] * target[:, 3:7]).sum(dim=1).abs()).mean()
    flags = nn.functional.binary_cross_entropy_with_logits(pred[:, 7:], target[:, 7:])
    return position + rotation + flags


def train(
    dataset: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    steps: int = 300,
    batch_size: int = 8,
    lr: float = 1e-3,
    workers: int = 2,
    seed: int = 0,
    log_every: int = 20,
    policy: str = "cnn",
) -> list[float]:
    """Train a policy on the episodes under ``dataset`` for ``steps`` steps and save a
    checkpoint to ``out`` (when given): ``policy`` is ``cnn`` (:class:`KeyframePolicy`, the small
    regressor) or ``heatmap`` (:class:`drema.heatmap.HeatmapPolicy`). Returns every step's
    loss."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; the policies are {', '.join(POLICIES)}")
    torch.manual_seed(seed)
    data = KeyframeDataset(dataset)
    loader = DataLoader(
        data,
        batch_size=batch_size,
        shuffle=True,
        num_workers=workers,
        drop_last=False,
        persistent_workers=workers > 0,
    )
    grid = TopDownGrid()
    model: nn.Module
    if policy == "heatmap":
        model = HeatmapPolicy(len(data.joint_names) + 1, grid)
    else:
        model = KeyframePolicy(len(data.cameras), len(data.joint_names) + 1)
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    losses: list[float] = []
    start = time.time()
    while len(losses) < steps:
        for batch in loader:
            if policy == "heatmap":
                x, state = batch_inputs(batch, grid)
                loss = heatmap_loss(model(x, state), encode_action(batch["action"], grid))
            else:
                pred = model(
                    batch["rgb"], batch["depth"], batch["points"], batch["observation.state"]
                )
                loss = loss_fn(pred, batch["action"])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            losses.append(loss.item())
            if log_every and len(losses) % log_every == 0:
                print(
                    f"step {len(losses):5d}  loss {losses[-1]:.4f}  ({time.time() - start:.0f} s)",
                    flush=True,
                )
            if len(losses) >= steps:
                break
    if out is not None:
        save(model, data, out, policy)
    return losses


def save(
    model: nn.Module, data: KeyframeDataset, out: str | os.PathLike[str], policy: str = "cnn"
) -> None:
    """A checkpoint: weights plus what the evaluator needs to rebuild the inputs."""
    sample = data[0]
    config: dict[str, Any] = {
        "policy": policy,
        "cameras": data.cameras,
        "joint_names": data.joint_names,
        "image_size": list(sample["rgb"].shape[-2:]),
        "state_dim": len(data.joint_names) + 1,
    }
    torch.save({"model": model.state_dict(), "config": config}, os.fspath(out))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m drema.train", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True, help="a generated dataset (or a folder of episodes)")
    p.add_argument("--out", default="policy.pt", help="checkpoint to write (default: policy.pt)")
    p.add_argument("--steps", type=int, default=300, help="optimiser steps (default: 300)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers (default: 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--policy",
        default="cnn",
        choices=POLICIES,
        help="cnn (a small regressor) or heatmap (top-down translation heatmap; default: cnn)",
    )
    a = p.parse_args(argv)
    losses = train(
        a.dataset, a.out, a.steps, a.batch_size, a.lr, a.workers, a.seed, policy=a.policy
    )
    last = losses[-min(10, len(losses)) :]
    print(f"trained {len(losses)} steps; final loss {sum(last) / len(last):.4f}; wrote {a.out}")
    if not all(math.isfinite(v) for v in losses):
        raise SystemExit("the loss diverged")


if __name__ == "__main__":
    main()
