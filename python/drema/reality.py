"""Where the experiment's demos, scans and test episodes come from: a ``Reality``.

A reality records expert demos and scans as the MCAP files a user would hand drema, and runs a
policy closed-loop on test scenes. drema builds, imagines and trains on those files alone:

- ``reference`` (:class:`ReferenceReality`): drema's own reference suite (docs/tasks.md) —
  the rapier scene drema's verifier also uses, the bundled Panda, the reference renderer.
- ``pybullet`` (:class:`drema.pybullet_reality.PyBulletReality`): the same tasks in PyBullet —
  pybullet_data's Panda (its URDF and meshes), PyBullet's physics and TinyRenderer, demos and
  scans written as ROS 2 bags and imported with ``drema-cli import ros2``.

Both take the same policies (``policy(observation) -> action | None``, the dicts of
:mod:`drema.tasks`) and the same seeds, variations and placements; success is the task's own
check. :class:`ExpertPolicy` replays the scripted expert's keyframes — as they are, or through
the heatmap policy's action coding — to measure what the action space allows.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

import drema.tasks
from drema.tasks import VARIATIONS

REALITIES = ("reference", "pybullet")


class Reality(Protocol):
    """What the experiment needs of a world: ``name``, the ``tasks`` laid out in it, the
    ``package_path`` roots its robot's meshes resolve from, and three calls."""

    name: str
    tasks: tuple[str, ...]
    package_path: tuple[Path, ...]

    def record(
        self, task: str, out: Path, episodes: int, seed: int = 0, size: int | None = None
    ) -> list[Path]:
        """Expert demos (seeds ``seed``…, variations cycling, in distribution) as drema
        episodes in ``out``; returns the files (failed expert runs left out)."""
        ...

    def scan(self, task: str, out: Path, seed: int = 0, variation: int = 0) -> Any:
        """A scan of the instance's initial scene, written to ``out`` (a scan episode)."""
        ...

    def evaluate(
        self,
        policy: Callable[[dict[str, Any]], dict[str, Any] | None],
        task: str,
        episodes: int = 10,
        seed: int = 1000,
        placement: str = "id",
        max_keyframes: int = 12,
        size: int | None = None,
    ) -> dict[str, Any]:
        """Closed-loop evaluation: ``success_rate`` and ``outcomes`` (``seed``, ``success``,
        ``keyframes``, ``reason``)."""
        ...


class ReferenceReality:
    """drema's reference suite (:mod:`drema.tasks`): rapier physics, the bundled Panda, the
    reference renderer."""

    name = "reference"
    tasks = tuple(VARIATIONS)
    package_path: tuple[Path, ...] = ()

    def __init__(self, size: int = 128) -> None:
        self.size = size

    def record(
        self, task: str, out: Path, episodes: int, seed: int = 0, size: int | None = None
    ) -> list[Path]:
        return [Path(p) for p in drema.tasks.record(task, out, episodes, seed, size or self.size)]

    def scan(self, task: str, out: Path, seed: int = 0, variation: int = 0) -> None:
        drema.tasks.scan(task, out, seed=seed, variation=variation)

    def evaluate(self, policy, task, episodes=10, seed=1000, placement="id", max_keyframes=12,
                 size=None):  # fmt: skip
        return drema.tasks.evaluate(
            policy, task, episodes, seed, placement, max_keyframes, size or self.size
        )


def reality_of(name: str, size: int = 128, bundled_robot: bool = False) -> Reality:
    """The reality called ``name`` (``reference`` or ``pybullet``). ``bundled_robot``
    (PyBullet only): its bags are imported without a URDF, so the world models use drema's
    bundled Panda."""
    if name == "reference":
        return ReferenceReality(size)
    if name == "pybullet":
        from drema.pybullet_reality import PyBulletReality

        return PyBulletReality(size, bundled_robot=bundled_robot)
    raise ValueError(f"unknown reality {name!r}; the realities are {', '.join(REALITIES)}")


class ExpertPolicy:
    """The scripted expert as a policy: episode ``i`` of an evaluation (seeds ``seed + i``,
    variation ``i % variations``, ``placement``) gets its instance's expert keyframes, then
    None. With ``grid`` each keyframe goes through the heatmap policy's action space first
    (:func:`drema.heatmap.encode_action` → :func:`~drema.heatmap.decode_action`): the ceiling
    of any policy that answers in those bins."""

    def __init__(self, task: str, seed: int, placement: str, grid: Any = None) -> None:
        self.task, self.seed, self.placement, self.grid = task, seed, placement, grid
        self.episode = -1
        self.keys: list[dict[str, Any]] = []

    def __call__(self, observation: dict[str, Any]) -> dict[str, Any] | None:
        k = observation["keyframe_index"]
        if k == 0:
            self.episode += 1
            v = self.episode % VARIATIONS[self.task]
            inst = drema.tasks.instance(self.task, v, self.seed + self.episode, self.placement)
            self.keys = inst["expert"]
        if k >= len(self.keys):
            return None
        key = dict(self.keys[k])
        if self.grid is not None:
            key = coded(key, self.grid)
        return key


def coded(key: dict[str, Any], grid: Any) -> dict[str, Any]:
    """A keyframe action after the heatmap policy's action coding (encode → decode)."""
    from drema.heatmap import decode_action, encode_action
    from drema.torch import matrix_to_quaternion, quaternion_to_matrix

    m = np.asarray(key["t_world_tcp"], dtype=np.float64)
    q = matrix_to_quaternion(m[:3, :3])
    a = torch.tensor(
        [[*m[:3, 3], *q, float(key["gripper_open"]), float(key.get("ignore_collisions", False))]],
        dtype=torch.float32,
    )
    t = encode_action(a, grid)
    out = decode_action(t["cell"], t["height"], t["rotation"], t["flags"], grid)[0]
    out = out.double().numpy()
    return {
        "t_world_tcp": quaternion_to_matrix(out[3:7], out[:3]),
        "gripper_open": bool(out[7] > 0.5),
        "ignore_collisions": bool(out[8] > 0.5),
    }


__all__ = ["REALITIES", "Reality", "ReferenceReality", "reality_of", "ExpertPolicy", "coded"]
