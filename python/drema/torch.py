"""PyTorch datasets over drema episodes (generated datasets or demo folders).

``KeyframeDataset`` yields one sample per keyframe: what the cameras saw before it and the
keyframe action that followed — the PerAct/RLBench keyframe-policy setting — with feature names
after LeRobot's conventions.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

import drema


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """Rotation part of a 4×4 (or 3×3) matrix → unit quaternion (x, y, z, w), w ≥ 0."""
    r = m[:3, :3]
    t = np.trace(r)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def quaternion_to_matrix(q: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) and position (metres) → 4×4 pose."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = position
    return m


TRANSFORM_KINDS = ("identity", "translation", "environment_rotation", "object_rotation")


def transform_kind(transform: dict[str, Any]) -> str:
    """The kind of a dataset record's ``transform`` (docs/generate.md): ``identity``,
    ``translation`` (an environment transform without yaw), ``environment_rotation`` or
    ``object_rotation``."""
    kind = transform["kind"]
    if kind == "environment":
        return "translation" if transform["yaw"] == 0.0 else "environment_rotation"
    return kind


def episode_files(
    path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    kinds: Sequence[str] | None = None,
) -> list[str]:
    """The episodes of a generated dataset (its accepted files, from dataset.json) or every
    ``*.mcap`` in a folder (e.g. demos), sorted; a list of such folders (or of episode files)
    gives their files in order. ``kinds`` keeps only a generated dataset's episodes whose
    transform is of one of those kinds (:data:`TRANSFORM_KINDS`); it does not filter demos."""
    if not isinstance(path, (str, os.PathLike)):
        return [f for p in path for f in episode_files(p, kinds)]
    p = os.fspath(path)
    if os.path.isfile(p):
        return [p]
    if kinds is not None:
        unknown = sorted(set(kinds) - set(TRANSFORM_KINDS))
        if unknown:
            raise ValueError(f"unknown transform kind {unknown[0]!r}; kinds: {TRANSFORM_KINDS}")
    manifest = os.path.join(p, "dataset.json")
    if os.path.isfile(manifest):
        with open(manifest) as f:
            data = json.load(f)
        return [
            os.path.join(p, r["file"])
            for r in data["candidates"]
            if r["accepted"] and (kinds is None or transform_kind(r["transform"]) in kinds)
        ]
    return sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".mcap"))


def observation_features(
    cameras: dict[str, Any], names: Sequence[str], i: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB float32 [C, 3, H, W] in 0–1, depth [C, 1, H, W] metres (0 = none) and world points
    [C, 3, H, W] metres (0 where no depth) of observation ``i`` of the named cameras."""
    rgb, depth, points = [], [], []
    for name in names:
        c = cameras[name]
        get = (lambda k, c=c: c[k]) if isinstance(c, dict) else (lambda k, c=c: getattr(c, k))
        rgb.append(get("rgb")[i].astype(np.float32).transpose(2, 0, 1) / 255.0)
        d = np.nan_to_num(get("depth")[i].astype(np.float32), nan=0.0)
        depth.append(d[None])
        pts = drema.back_project(d, get("intrinsics")[i], get("t_world_camera")[i])
        points.append(np.nan_to_num(pts, nan=0.0).transpose(2, 0, 1))
    return np.stack(rgb), np.stack(depth), np.stack(points)


class KeyframeDataset(Dataset):
    """One sample per keyframe of every episode under ``dataset_dir`` — a generated dataset, a
    folder of episodes, or a list of either (:func:`episode_files`; ``kinds`` filters a
    generated dataset's episodes by transform kind).

    Sample ``(episode e, keyframe k)`` holds what the cameras saw before keyframe ``k`` (the
    observation at the start for k = 0, after keyframe k − 1 otherwise) and keyframe ``k`` as the
    target:

    - ``observation.images.<cam>``: float32 [3, H, W], RGB in 0–1, for each camera;
    - ``rgb`` float32 [cams, 3, H, W], ``depth`` float32 [cams, 1, H, W] metres (0 = none),
      ``points`` float32 [cams, 3, H, W]: the back-projected depth in the world frame, metres;
    - ``observation.state``: float32 [J + 1]: the joint positions (rad, finger joints m) at that
      moment, in ``joint_names`` order, then whether the gripper was open (1) or closed (0);
    - ``action``: float32 [9]: the keyframe's TCP position (world, metres), quaternion
      (x, y, z, w, w ≥ 0), ``gripper_open`` and ``ignore_collisions`` (0/1);
    - ``task``: the language instruction; ``episode_index``, ``frame_index`` (= k).

    ``cameras`` picks and orders the cameras (default: every camera of the first episode, by
    name). Works with ``DataLoader(num_workers=n)``: each worker reads episodes on demand and
    keeps the last one.
    """

    def __init__(
        self,
        dataset_dir: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
        cameras: Sequence[str] | None = None,
        kinds: Sequence[str] | None = None,
    ) -> None:
        self.files = episode_files(dataset_dir, kinds)
        if not self.files:
            where = (
                os.fspath(dataset_dir)
                if isinstance(dataset_dir, (str, os.PathLike))
                else ", ".join(os.fspath(d) for d in dataset_dir)
            )
            raise drema.DremaError(f"{where}: no episodes")
        first = drema.inspect(self.files[0])
        available = sorted(c["name"] for c in first["cameras"])
        self.cameras = list(cameras) if cameras is not None else available
        missing = [c for c in self.cameras if c not in available]
        if missing:
            raise drema.DremaError(
                f"{self.files[0]}: no camera {missing[0]!r} (it has {available})"
            )
        self.index: list[tuple[int, int]] = []
        for e, f in enumerate(self.files):
            n = len(drema.inspect(f)["keyframes"])
            self.index += [(e, k) for k in range(n)]
        self.joint_names = drema.read_episode(self.files[0]).joint_names
        self._cache: tuple[int, drema.Episode] | None = None

    def __len__(self) -> int:
        return len(self.index)

    def _episode(self, e: int) -> drema.Episode:
        if self._cache is None or self._cache[0] != e:
            self._cache = (e, drema.read_episode(self.files[e]))
        return self._cache[1]

    def __getitem__(self, i: int) -> dict[str, Any]:
        e, k = self.index[i]
        ep = self._episode(e)
        rgb, depth, points = observation_features(ep.cameras, self.cameras, k)
        t_obs = ep.cameras[self.cameras[0]].time_ns[k]
        step = int(np.argmin(np.abs(ep.step_time_ns.astype(np.int64) - np.int64(t_obs))))
        order = [ep.joint_names.index(n) for n in self.joint_names]
        joints = ep.joint_positions[step, order]
        was_open = 1.0 if k == 0 else float(ep.keyframe_gripper_open[k - 1])
        state = np.concatenate([joints, [was_open]]).astype(np.float32)
        pose = ep.keyframe_t_world_tcp[k]
        action = np.concatenate(
            [
                pose[:3, 3],
                matrix_to_quaternion(pose),
                [float(ep.keyframe_gripper_open[k]), float(ep.keyframe_ignore_collisions[k])],
            ]
        ).astype(np.float32)
        sample: dict[str, Any] = {
            f"observation.images.{c}": torch.from_numpy(rgb[j]) for j, c in enumerate(self.cameras)
        }
        sample.update(
            {
                "rgb": torch.from_numpy(rgb),
                "depth": torch.from_numpy(depth),
                "points": torch.from_numpy(points),
                "observation.state": torch.from_numpy(state),
                "action": torch.from_numpy(action),
                "task": ep.instruction,
                "episode_index": e,
                "frame_index": k,
            }
        )
        return sample
