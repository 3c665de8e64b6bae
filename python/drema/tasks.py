"""The reference task suite from Python: record demos, scan scenes, evaluate a policy.

A policy is a callable ``policy(observation) -> action | None``. ``observation`` is a dict with
``keyframe_index``, ``instruction``, ``cameras`` (name → dict of numpy arrays as in
:func:`drema.read_episode`, one observation each: ``rgb`` [1, H, W, 3], ``depth`` [1, H, W],
``mask``, ``intrinsics`` [1, 4], ``t_world_camera`` [1, 4, 4]), ``joint_names``,
``joint_positions`` [J] and ``t_world_tcp`` [4, 4]. ``action`` is a dict with ``t_world_tcp``
(4×4, the next keyframe's TCP pose in the world), ``gripper_open`` (bool) and optionally
``ignore_collisions``; returning None ends the episode.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Any

from drema import _drema

# How many variations each task has (colours, targets): a task's demos cycle through them.
VARIATIONS = {
    "slide_block": 4,
    "place_cube": 3,
    "pick_cup": 2,
    "stack_blocks": 2,
    "put_in_box": 2,
    "lid_on_jar": 2,
}

TASKS = ("slide_block", "place_cube", "pick_cup", "stack_blocks", "put_in_box", "lid_on_jar")


def record(
    task: str, out: str | os.PathLike[str], episodes: int = 1, seed: int = 0, size: int = 128
) -> list[str]:
    """Record ``episodes`` expert demos of ``task`` into ``out``; returns the files written."""
    return [os.fspath(p) for p in _drema.tasks_record(task, os.fspath(out), episodes, seed, size)]


def scan(task: str, out: str | os.PathLike[str], seed: int = 0, variation: int = 0) -> None:
    """Write a scan of ``task``'s scene (144 views, 320×240) to ``out``."""
    _drema.tasks_scan(task, os.fspath(out), seed, variation)


def evaluate(
    policy: Callable[[dict[str, Any]], dict[str, Any] | None],
    task: str,
    episodes: int = 10,
    seed: int = 1000,
    placement: str = "id",
    max_keyframes: int = 12,
    size: int = 128,
) -> dict[str, Any]:
    """Run ``policy`` closed-loop on ``episodes`` instances of ``task`` (seeds from ``seed``;
    placement ``"id"`` or ``"ood"``); returns ``success_rate`` and every episode's outcome.
    An exception inside ``policy`` stops the evaluation and is re-raised."""
    return json.loads(
        _drema.tasks_evaluate(task, policy, episodes, seed, placement, max_keyframes, size)
    )


def instance(task: str, variation: int, seed: int, placement: str = "id") -> dict[str, Any]:
    """One instance of ``task`` as data, to lay it out in another simulator: ``instruction``,
    ``objects`` (label order: ``name``, ``label``, ``color`` [r, g, b] 0–255, ``pose`` 4×4 in
    the world, ``shape`` — ``kind`` ``cuboid``/``sphere``/``cylinder``/``capsule``/``mesh``/
    ``compound`` with sizes in metres, cylinders along z —, ``mass_kg`` or ``density``,
    ``friction``, ``restitution``, ``fixed``, ``collidable``), ``expert`` (the scripted
    expert's keyframes: ``t_world_tcp`` 4×4, ``gripper_open``, ``ignore_collisions``) and
    ``success`` (the condition, a dict). The same seed, variation and placement give the same
    instance :func:`evaluate` and :func:`record` use."""
    d = _drema.tasks_instance(task, variation, seed, placement)
    d["success"] = json.loads(d["success"])
    return d


def check(
    task: str, variation: int, seed: int, placement: str, poses: dict[str, Any]
) -> str | None:
    """The success condition of that instance on object poses measured elsewhere (name → 4×4
    world pose, metres): None when it holds, otherwise why not."""
    return _drema.tasks_check(task, variation, seed, placement, poses)


def rig(size: int = 128) -> list[dict[str, Any]]:
    """The policy cameras (``size`` × ``size`` pixels), fixed ones first: ``name``, ``width``,
    ``height``, ``fov_y`` (radians), ``intrinsics`` (fx, fy, cx, cy; pixel centres at
    integers) and ``t_world_camera`` (4×4, OpenCV optical frame) or, for ``wrist``,
    ``t_hand_camera`` (4×4 in the robot's wrist link)."""
    return _drema.tasks_rig(size)
