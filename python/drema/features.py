"""What a keyframe policy is conditioned on, and a cache of its inputs.

Both policies (:class:`drema.train.KeyframePolicy` and :class:`drema.heatmap.HeatmapPolicy`)
read the same conditioning vector: the proprioceptive state of
:class:`drema.torch.KeyframeDataset` (joint positions, then whether the gripper is open), the
keyframe index one-hot (PerAct's timestep input) and the instruction as a hashed bag of words
(the task's variations differ by a colour word: "slide the block to the red target"). A policy
without language could not tell variations apart.

:class:`FeatureCache` reads a :class:`~drema.torch.KeyframeDataset` once and keeps what the
policies train on in memory — the top-down grid of :func:`drema.heatmap.top_down`, the camera
images at half resolution for the CNN, the conditioning and the action — so that training
costs the network's time, not the episode decoding's. Evaluation computes the same inputs from
the live observation with the same functions.
"""

from __future__ import annotations

import os
import re
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from drema.heatmap import TopDownGrid, top_down

MAX_KEYFRAMES = 16  # the keyframe index is one-hot over this many (later ones share the last)
LANGUAGE_DIM = 32  # hashed bag-of-words buckets


def instruction_features(texts: Sequence[str]) -> torch.Tensor:
    """Instructions → float32 [B, LANGUAGE_DIM]: each lower-case word adds 1 to bucket
    ``crc32(word) % LANGUAGE_DIM``; rows are L2-normalised. Deterministic across runs and
    machines (no Python hash seed)."""
    out = torch.zeros(len(texts), LANGUAGE_DIM)
    for i, text in enumerate(texts):
        for word in re.findall(r"[a-z0-9]+", text.lower()):
            out[i, zlib.crc32(word.encode()) % LANGUAGE_DIM] += 1.0
    return out / out.norm(dim=1, keepdim=True).clamp(min=1e-6)


def conditioning(
    state: torch.Tensor, keyframe_index: torch.Tensor, texts: Sequence[str]
) -> torch.Tensor:
    """State [B, S] + keyframe index [B] + instructions → float32 [B, S + MAX_KEYFRAMES +
    LANGUAGE_DIM]."""
    k = keyframe_index.long().clamp(0, MAX_KEYFRAMES - 1)
    time = torch.nn.functional.one_hot(k, MAX_KEYFRAMES).float()
    return torch.cat([state.float(), time, instruction_features(texts)], dim=1)


def conditioning_dim(state_dim: int) -> int:
    """The length of :func:`conditioning` for a state of ``state_dim``."""
    return state_dim + MAX_KEYFRAMES + LANGUAGE_DIM


def camera_images(
    rgb: torch.Tensor, depth: torch.Tensor, points: torch.Tensor, stride: int = 2
) -> torch.Tensor:
    """The CNN's input: [B, C, 7, H/stride, W/stride] (RGB, depth, world points), every
    ``stride``-th pixel (subsampling, not averaging, so depth and points stay on surfaces)."""
    x = torch.cat([rgb, depth, points], dim=2)
    return x[..., ::stride, ::stride].contiguous()


class FeatureCache:
    """Every sample of a :class:`~drema.torch.KeyframeDataset`, as tensors in memory:

    - ``grid`` float16 [N, 5, G, G]: :func:`drema.heatmap.top_down` of the sample's cameras;
    - ``images`` float16 [N, C, 7, H/2, W/2]: :func:`camera_images` (when ``images``);
    - ``state`` float32 [N, S], ``keyframe`` int64 [N], ``action`` float32 [N, 9];
    - ``instructions`` list[str]; ``episode`` int64 [N] (index into ``files``).

    Caches concatenate with :meth:`concat` and select rows with :meth:`subset`."""

    def __init__(self, tensors: dict[str, Any], files: list[str]) -> None:
        self.tensors = tensors
        self.files = files
        self._conditioning: torch.Tensor | None = None
        self._previous: torch.Tensor | None = None

    @classmethod
    def of(
        cls,
        dataset: Any,
        grid: TopDownGrid,
        images: bool = True,
        batch_size: int = 16,
        workers: int = 0,
    ) -> FeatureCache:
        """Reads every sample of ``dataset`` in order, ``workers`` DataLoader processes."""
        from torch.utils.data import DataLoader

        parts: dict[str, list[Any]] = {
            k: [] for k in ("grid", "images", "state", "keyframe", "action", "episode")
        }
        instructions: list[str] = []
        loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)
        for batch in loader:
            rgb, depth, points = batch["rgb"], batch["depth"], batch["points"]
            parts["grid"].append(top_down(rgb, points, grid).half())
            if images:
                parts["images"].append(camera_images(rgb, depth, points).half())
            parts["state"].append(batch["observation.state"])
            parts["keyframe"].append(batch["frame_index"])
            parts["action"].append(batch["action"])
            parts["episode"].append(batch["episode_index"])
            instructions.extend(batch["task"])
        tensors: dict[str, Any] = {k: torch.cat(v) for k, v in parts.items() if v}
        tensors["instructions"] = instructions
        return cls(tensors, list(dataset.files))

    def __len__(self) -> int:
        return len(self.tensors["instructions"])

    def subset(self, rows: Sequence[int] | np.ndarray | torch.Tensor) -> FeatureCache:
        """The rows ``rows`` (episode indices keep pointing into ``files``)."""
        index = torch.as_tensor(np.asarray(rows, dtype=np.int64))
        tensors: dict[str, Any] = {
            k: v[index] for k, v in self.tensors.items() if isinstance(v, torch.Tensor)
        }
        tensors["instructions"] = [self.tensors["instructions"][i] for i in index.tolist()]
        return FeatureCache(tensors, self.files)

    def episodes_of(self, files: set[str]) -> FeatureCache:
        """The samples of the episodes whose file is in ``files``."""
        keep = [i for i, f in enumerate(self.files) if f in files]
        rows = torch.isin(self.tensors["episode"], torch.tensor(keep, dtype=torch.int64))
        return self.subset(torch.nonzero(rows).flatten())

    @staticmethod
    def concat(caches: Sequence[FeatureCache]) -> FeatureCache:
        """One cache of several (episode indices are renumbered into the joined ``files``)."""
        caches = [c for c in caches if len(c)]
        if not caches:
            raise ValueError("no samples to train on")
        tensors: dict[str, Any] = {}
        offset, files, episodes = 0, [], []
        for c in caches:
            episodes.append(c.tensors["episode"] + offset)
            offset += len(c.files)
            files += c.files
        for k in caches[0].tensors:
            if k == "instructions":
                tensors[k] = [t for c in caches for t in c.tensors[k]]
            elif k != "episode" and all(k in c.tensors for c in caches):
                tensors[k] = torch.cat([c.tensors[k] for c in caches])
        tensors["episode"] = torch.cat(episodes)
        return FeatureCache(tensors, files)

    def save(self, path: str) -> None:
        """Writes the cache (torch.save; temporary file, then rename)."""
        tmp = f"{path}.tmp"
        torch.save({"tensors": self.tensors, "files": self.files}, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str) -> FeatureCache:
        data = torch.load(path, map_location="cpu", weights_only=False)
        return cls(data["tensors"], data["files"])

    def conditioning(self, rows: torch.Tensor) -> torch.Tensor:
        """:func:`conditioning` of the rows ``rows`` (computed for every row once, on first use:
        training asks for it every step)."""
        if self._conditioning is None:
            t = self.tensors
            self._conditioning = conditioning(t["state"], t["keyframe"], t["instructions"])
        return self._conditioning[rows]

    def previous_actions(self, rows: torch.Tensor) -> torch.Tensor:
        """float32 [len(rows), 9]: each row's previous keyframe action in its episode (the
        same episode's keyframe k − 1: TCP position m, quaternion x, y, z, w, flags; world
        frame) — all zeros at keyframe 0 or where that sample is not in the cache. Computed for
        every row once, on first use."""
        if self._previous is None:
            t = self.tensors
            keys = list(zip(t["episode"].tolist(), t["keyframe"].tolist()))
            where = {key: i for i, key in enumerate(keys)}
            source = torch.tensor([where.get((e, k - 1), -1) for e, k in keys])
            previous = t["action"][source.clamp(min=0)].float()
            self._previous = torch.where((source >= 0)[:, None], previous, 0.0)
        return self._previous[rows]


__all__ = [
    "MAX_KEYFRAMES",
    "LANGUAGE_DIM",
    "instruction_features",
    "conditioning",
    "conditioning_dim",
    "camera_images",
    "FeatureCache",
]
