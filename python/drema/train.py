"""Keyframe policies and their trainer: ``python -m drema.train --dataset DIR``.

Two policies read the same data (:class:`drema.torch.KeyframeDataset`, through the in-memory
:class:`drema.features.FeatureCache`) and the same conditioning (state, keyframe index,
instruction; :func:`drema.features.conditioning`):

- ``cnn`` (:class:`KeyframePolicy`): each camera's RGB, depth and world-frame points (7
  channels, every second pixel) through a shared small CNN, concatenated with the conditioning,
  regress the next keyframe: TCP position (metres), quaternion (x, y, z, w), gripper-open and
  ignore-collisions logits;
- ``heatmap`` (:class:`drema.heatmap.HeatmapPolicy`): the PerAct-family policy — a top-down
  translation heatmap, discrete rotation and height bins, flag logits.

It trains on the CPU in minutes; PerAct, RVT and the like plug into
:class:`drema.torch.KeyframeDataset` the same way.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import asdict
from typing import Any

import torch
from torch import nn

from drema.features import FeatureCache, conditioning_dim
from drema.heatmap import (
    Augmentation,
    HeatmapPolicy,
    TopDownGrid,
    augment,
    encode_action,
    heatmap_loss,
)
from drema.torch import KeyframeDataset

POLICIES = ("cnn", "heatmap")
NO_AUGMENTATION = Augmentation()
PRECISIONS = ("float32", "bfloat16")
SCHEDULES = ("constant", "cosine")


class KeyframePolicy(nn.Module):
    """cams × [7, H, W] images + conditioning [D] → action [9] (position, quaternion, two
    logits)."""

    def __init__(self, cameras: int, cond_dim: int, width: int = 32) -> None:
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
            nn.Linear(cameras * width * 16 + cond_dim, 256),
            nn.ReLU(),
            nn.Linear(256, 9),
        )

    def forward(self, images: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        b = images.shape[0]
        features = self.encoder(images.flatten(0, 1)).view(b, -1)
        out = self.head(torch.cat([features, cond], dim=1))
        quaternion = nn.functional.normalize(out[:, 3:7], dim=1)
        return torch.cat([out[:, :3], quaternion, out[:, 7:]], dim=1)

    def act(self, images: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The keyframe actions [B, 9] (flags 0/1)."""
        out = self.forward(images, cond)
        return torch.cat([out[:, :7], (out[:, 7:] > 0).float()], dim=1)


def loss_fn(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Position MSE (m²·100) + quaternion 1 − |q·q̂| + BCE on gripper and collision flags."""
    position = 100.0 * ((pred[:, :3] - target[:, :3]) ** 2).sum(dim=1).mean()
    rotation = (1.0 - (pred[:, 3:7] * target[:, 3:7]).sum(dim=1).abs()).mean()
    flags = nn.functional.binary_cross_entropy_with_logits(pred[:, 7:], target[:, 7:])
    return position + rotation + flags


def make_policy(
    policy: str,
    cameras: int,
    state_dim: int,
    grid: TopDownGrid,
    width: int | None = None,
    joint_state: bool = True,
    previous_keyframe: bool = False,
) -> nn.Module:
    """A fresh ``cnn`` or ``heatmap`` policy for ``cameras`` cameras and a state of
    ``state_dim`` (joint positions, then the gripper flag); ``width`` channels (default 32 and
    16). ``joint_state=False``: the heatmap policy reads only the state's gripper flag;
    ``previous_keyframe``: it also reads the previous keyframe action (both heatmap only)."""
    if policy == "heatmap":
        unread = 0 if joint_state else state_dim - 1
        return HeatmapPolicy(
            conditioning_dim(state_dim), grid, width or 16, unread, previous_keyframe
        )
    if policy == "cnn":
        return KeyframePolicy(cameras, conditioning_dim(state_dim), width or 32)
    raise ValueError(f"unknown policy {policy!r}; the policies are {', '.join(POLICIES)}")


def fit(
    model: nn.Module,
    cache: FeatureCache,
    steps: int,
    batch_size: int = 16,
    lr: float = 1e-3,
    seed: int = 0,
    log_every: int = 0,
    augmentation: Augmentation = NO_AUGMENTATION,
    precision: str = "float32",
    schedule: str = "constant",
) -> list[float]:
    """Trains ``model`` on ``cache`` for ``steps`` Adam steps of ``batch_size`` samples
    (reshuffled each epoch by a generator seeded with ``seed``); returns every step's loss.
    A heatmap policy's samples go through ``augmentation`` (:func:`drema.heatmap.augment`,
    drawn from the same generator) every time they are drawn.

    ``precision``: ``float32``, or ``bfloat16`` — the forward pass under
    ``torch.autocast("cpu", torch.bfloat16)`` (weights, optimiser and loss stay float32;
    about 1.5× faster a step on a CPU with AVX-512 BF16, docs/performance.md).
    ``schedule``: the learning rate ``constant``, or ``cosine`` — decayed from ``lr`` to 0
    over the ``steps`` (half a cosine period)."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; one of {', '.join(PRECISIONS)}")
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown schedule {schedule!r}; one of {', '.join(SCHEDULES)}")
    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    decay = (
        torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, max(steps, 1))
        if schedule == "cosine"
        else None
    )
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bfloat16")
    heatmap = isinstance(model, HeatmapPolicy)
    grid = model.grid if heatmap else None
    if heatmap:
        # NHWC convolutions: 81 against 97 ms a step on one core (docs/performance.md).
        model.to(memory_format=torch.channels_last)
    t = cache.tensors
    n = len(cache)
    losses: list[float] = []
    start = time.time()
    model.train()
    while len(losses) < steps:
        order = torch.randperm(n, generator=generator)
        for i in range(0, n, batch_size):
            rows = order[i : i + batch_size]
            cond = cache.conditioning(rows)
            action = t["action"][rows]
            if heatmap:
                x = t["grid"][rows].float()
                previous = None
                if model.previous_keyframe:
                    previous = cache.previous_actions(rows)
                    if augmentation:
                        both = torch.stack([action, previous], dim=1)
                        x, both = augment(x, both, grid, augmentation, generator)
                        action, previous = both[:, 0], both[:, 1]
                elif augmentation:
                    x, action = augment(x, action, grid, augmentation, generator)
                target = encode_action(action, grid)
                x = x.contiguous(memory_format=torch.channels_last)
                with autocast:
                    out = model(x, cond, target["cell"], previous)
                loss = heatmap_loss({k: v.float() for k, v in out.items()}, target)
            else:
                with autocast:
                    out = model(t["images"][rows].float(), cond)
                loss = loss_fn(out.float(), action)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if decay is not None:
                decay.step()
            losses.append(loss.item())
            if log_every and len(losses) % log_every == 0:
                print(
                    f"step {len(losses):5d}  loss {losses[-1]:.4f}  ({time.time() - start:.0f} s)",
                    flush=True,
                )
            if len(losses) >= steps:
                break
    model.eval()
    return losses


def train(
    dataset: Any,
    out: str | os.PathLike[str] | None = None,
    steps: int = 300,
    batch_size: int = 16,
    lr: float = 1e-3,
    workers: int = 2,
    seed: int = 0,
    log_every: int = 20,
    policy: str = "cnn",
    grid: TopDownGrid | None = None,
    augmentation: Augmentation = NO_AUGMENTATION,
    joint_state: bool = True,
    precision: str = "float32",
    schedule: str = "constant",
    previous_keyframe: bool = False,
) -> list[float]:
    """Train a policy on the episodes under ``dataset`` (anything
    :class:`~drema.torch.KeyframeDataset` takes) for ``steps`` steps and save a checkpoint to
    ``out`` (when given): ``policy`` is ``cnn`` (:class:`KeyframePolicy`, the small regressor)
    or ``heatmap`` (:class:`drema.heatmap.HeatmapPolicy`). The samples are read once into a
    :class:`~drema.features.FeatureCache` (``workers`` reader processes). ``grid``: the
    heatmap policy's workspace (default :class:`~drema.heatmap.TopDownGrid`: x 0–0.9 m,
    y ±0.45 m, 64 cells); ``augmentation``: the heatmap policy's training-time roto-translation
    (:class:`~drema.heatmap.Augmentation`; default none); ``joint_state=False``: the heatmap
    policy reads only the gripper flag of the state; ``previous_keyframe``: it also reads the
    previous keyframe action; ``precision`` and ``schedule``: as :func:`fit`. Returns every
    step's loss."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; the policies are {', '.join(POLICIES)}")
    torch.manual_seed(seed)
    data = KeyframeDataset(dataset)
    grid = grid or TopDownGrid()
    cache = FeatureCache.of(data, grid, images=policy == "cnn", workers=workers)
    model = make_policy(
        policy, len(data.cameras), len(data.joint_names) + 1, grid, joint_state=joint_state,
        previous_keyframe=previous_keyframe,
    )  # fmt: skip
    losses = fit(
        model, cache, steps, batch_size, lr, seed, log_every, augmentation, precision, schedule
    )
    if out is not None:
        save(model, policy, data.cameras, data.joint_names, list(data[0]["rgb"].shape[-2:]), out)
    return losses


def save(
    model: nn.Module,
    policy: str,
    cameras: list[str],
    joint_names: list[str],
    image_size: list[int],
    out: str | os.PathLike[str],
) -> None:
    """A checkpoint: weights plus what the evaluator needs to rebuild the inputs (temporary
    file, then rename)."""
    config: dict[str, Any] = {
        "policy": policy,
        "cameras": list(cameras),
        "joint_names": list(joint_names),
        "image_size": list(image_size),
        "state_dim": len(joint_names) + 1,
        "width": model.encoder[0].out_channels
        if isinstance(model, KeyframePolicy)
        else model.heatmap.in_channels,
    }
    if isinstance(model, HeatmapPolicy):
        config["grid"] = asdict(model.grid)
        config["joint_state"] = model.unread_state == 0
        config["previous_keyframe"] = model.previous_keyframe
    tmp = f"{os.fspath(out)}.tmp"
    torch.save({"model": model.state_dict(), "config": config}, tmp)
    os.replace(tmp, os.fspath(out))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m drema.train", description=__doc__.splitlines()[0])
    p.add_argument(
        "--dataset",
        required=True,
        nargs="+",
        help="generated datasets or folders of episodes (demos); several are joined",
    )
    p.add_argument("--out", default="policy.pt", help="checkpoint to write (default: policy.pt)")
    p.add_argument("--steps", type=int, default=300, help="optimiser steps (default: 300)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers (default: 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--policy",
        default="cnn",
        choices=POLICIES,
        help="cnn (a small regressor) or heatmap (top-down translation heatmap; default: cnn)",
    )
    p.add_argument(
        "--workspace",
        default="0,0.9,-0.45,0.45",
        help="the heatmap's table area x0,x1,y0,y1 in metres, world frame (default: %(default)s)",
    )
    p.add_argument("--cells", type=int, default=64, help="heatmap cells per side (default: 64)")
    p.add_argument(
        "--augment-yaw",
        type=float,
        default=0.0,
        help="heatmap: turn each drawn sample by a yaw in ±DEG about the grid centre (default: 0)",
    )
    p.add_argument(
        "--augment-shift",
        type=float,
        default=0.0,
        help="heatmap: and shift it by up to ±M metres in x and y (default: 0)",
    )
    p.add_argument(
        "--no-joint-state",
        action="store_true",
        help="heatmap: read only the gripper flag of the state, not the joint positions",
    )
    p.add_argument(
        "--previous-keyframe",
        action="store_true",
        help="heatmap: also read the previous keyframe (position and yaw)",
    )
    p.add_argument(
        "--precision",
        default="float32",
        choices=PRECISIONS,
        help="bfloat16: the forward pass under CPU autocast, ~1.5x faster (default: float32)",
    )
    p.add_argument(
        "--lr-schedule",
        default="constant",
        choices=SCHEDULES,
        help="cosine: decay the learning rate to 0 over the steps (default: constant)",
    )
    a = p.parse_args(argv)
    try:
        x0, x1, y0, y1 = (float(v) for v in a.workspace.split(","))
    except ValueError:
        p.error(f"--workspace {a.workspace!r}: give four numbers x0,x1,y0,y1 (metres)")
    if not (x1 > x0 and y1 > y0 and a.cells >= 4 and a.cells % 4 == 0):
        p.error("--workspace needs x1 > x0 and y1 > y0, --cells a multiple of 4")
    grid = TopDownGrid(x0=x0, x1=x1, y0=y0, y1=y1, cells=a.cells)
    losses = train(
        a.dataset, a.out, a.steps, a.batch_size, a.lr, a.workers, a.seed, policy=a.policy,
        grid=grid, augmentation=Augmentation(a.augment_yaw, a.augment_shift),
        joint_state=not a.no_joint_state, precision=a.precision, schedule=a.lr_schedule,
        previous_keyframe=a.previous_keyframe,
    )  # fmt: skip
    last = losses[-min(10, len(losses)) :]
    print(f"trained {len(losses)} steps; final loss {sum(last) / len(last):.4f}; wrote {a.out}")
    if not all(math.isfinite(v) for v in losses):
        raise SystemExit("the loss diverged")


if __name__ == "__main__":
    main()
