"""drema: turn a few robot demonstrations into hundreds of verified new ones.

The heavy lifting is Rust (the ``drema._drema`` extension); this package re-exports it with
Python-friendly types. Every error drema raises derives from :class:`DremaError`.

Conventions (as everywhere in drema): metres, radians, seconds; world frame z up; poses are
4×4 homogeneous matrices ``T_a_b`` mapping frame b to frame a (``t_world_camera`` is the
camera's pose, OpenCV optical frame: x right, y down, z forward); intrinsics are
``(fx, fy, cx, cy)`` in pixels; RGB is uint8 ``[H, W, 3]``, depth float32 z-depth in metres
``[H, W]`` (0 or NaN = none), masks uint16 instance labels (0 = background).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from drema import _drema
from drema._drema import (
    FORMAT_VERSION,
    DremaError,
    FormatError,
    SimError,
    WorldError,
    __version__,
    inspect_json,
)

__all__ = [
    "FORMAT_VERSION",
    "DremaError",
    "FormatError",
    "SimError",
    "WorldError",
    "__version__",
    "inspect",
    "read_episode",
    "Episode",
    "CameraStream",
    "WorldModel",
    "build",
    "robot_surface",
    "generate",
]


def inspect(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Validate the episode MCAP at ``path`` and summarise it.

    Returns a dict with the task, instruction, variation, format and drema versions,
    ``duration_s``, ``steps``, ``objects``, ``topics`` (name, schema, encoding, message count),
    ``cameras`` (size, ``fx_fy_cx_cy`` in pixels, distortion, observation count) and
    ``keyframes`` (``ee_pose`` = T_world_tcp with position in metres and quaternion x, y, z, w;
    ``gripper_open``; ``ignore_collisions``; ``time_s``) — the same fields as
    ``drema-cli inspect --json``.

    Raises :class:`FormatError` naming the file and the problem when the file is not a valid
    episode.
    """
    return json.loads(inspect_json(os.fspath(path)))


@dataclass(frozen=True)
class CameraStream:
    """One camera's observations, N of them, in time order.

    ``rgb`` uint8 ``[N, H, W, 3]``; ``depth`` float32 ``[N, H, W]`` metres (NaN where absent);
    ``mask`` uint16 ``[N, H, W]`` or None; ``intrinsics`` float64 ``[N, 4]`` (fx, fy, cx, cy,
    pixels); ``t_world_camera`` float64 ``[N, 4, 4]``; ``time_ns`` uint64 ``[N]``.
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray | None
    intrinsics: np.ndarray
    t_world_camera: np.ndarray
    time_ns: np.ndarray

    def points_world(self, i: int) -> np.ndarray:
        """Observation ``i``'s depth back-projected into the world frame: float32 ``[H, W, 3]``
        metres (NaN where there is no depth)."""
        return back_project(self.depth[i], self.intrinsics[i], self.t_world_camera[i])


def back_project(
    depth: np.ndarray, intrinsics: np.ndarray, t_world_camera: np.ndarray
) -> np.ndarray:
    """z-depth ``[H, W]`` (metres) seen with pinhole ``intrinsics`` (fx, fy, cx, cy) from
    ``t_world_camera`` (4×4) → world points ``[H, W, 3]`` float32, NaN where depth is 0/NaN."""
    fx, fy, cx, cy = intrinsics
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth.astype(np.float64)
    z = np.where(z > 0, z, np.nan)
    cam = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
    world = cam @ t_world_camera[:3, :3].T + t_world_camera[:3, 3]
    return world.astype(np.float32)


@dataclass(frozen=True)
class Episode:
    """An episode (demo, imagined episode or scan) read by :func:`read_episode`.

    ``metadata``: task, instruction, variation, source_demo, transform, verification_error, …
    ``keyframe_t_world_tcp`` float64 ``[K, 4, 4]``; ``keyframe_gripper_open`` and
    ``keyframe_ignore_collisions`` bool ``[K]``; ``keyframe_time_ns`` uint64 ``[K]``;
    ``keyframe_objects`` name → float64 ``[K, 4, 4]`` (poses after each keyframe);
    ``joint_names``; ``joint_positions`` float64 ``[S, J]`` at ``step_time_ns`` ``[S]``;
    ``cameras`` name → :class:`CameraStream`; ``robot_urdf`` the URDF text and
    ``robot_description`` the robot description (``robot.toml`` text), if attached.
    """

    metadata: dict[str, Any]
    keyframe_t_world_tcp: np.ndarray
    keyframe_gripper_open: np.ndarray
    keyframe_ignore_collisions: np.ndarray
    keyframe_time_ns: np.ndarray
    keyframe_objects: dict[str, np.ndarray]
    joint_names: list[str]
    joint_positions: np.ndarray
    step_time_ns: np.ndarray
    cameras: dict[str, CameraStream]
    robot_urdf: str | None
    robot_description: str | None = None

    @property
    def task(self) -> str:
        return self.metadata["task"]

    @property
    def instruction(self) -> str:
        return self.metadata["instruction"]


def _stream(d: dict[str, Any]) -> CameraStream:
    return CameraStream(
        rgb=d["rgb"],
        depth=d["depth"],
        mask=d.get("mask"),
        intrinsics=d["intrinsics"],
        t_world_camera=d["t_world_camera"],
        time_ns=d["time_ns"],
    )


def read_episode(path: str | os.PathLike[str]) -> Episode:
    """Read a whole episode MCAP into numpy arrays (the arrays own the decoded buffers; no
    copies). Raises :class:`FormatError` naming the file and the problem."""
    raw = _drema.read_episode(os.fspath(path))
    k = raw["keyframes"]
    s = raw["steps"]
    return Episode(
        metadata=json.loads(raw["metadata"]),
        keyframe_t_world_tcp=k["t_world_tcp"],
        keyframe_gripper_open=k["gripper_open"],
        keyframe_ignore_collisions=k["ignore_collisions"],
        keyframe_time_ns=k["time_ns"],
        keyframe_objects=dict(k["objects"]),
        joint_names=list(s["joint_names"]),
        joint_positions=s["joint_positions"],
        step_time_ns=s["time_ns"],
        cameras={name: _stream(c) for name, c in raw["cameras"].items()},
        robot_urdf=raw["robot_urdf"],
        robot_description=raw.get("robot_description"),
    )


class WorldModel:
    """A world model directory written by ``drema-cli build`` / :func:`build`."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.manifest: dict[str, Any] = json.loads(inner.manifest_json())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> WorldModel:
        """Load ``path/world.json`` and everything it names; raises :class:`WorldError`."""
        return cls(_drema.WorldModel.load(os.fspath(path)))

    @property
    def objects(self) -> list[str]:
        """Object names, in label order (labels 1, 2, …)."""
        return [o["name"] for o in self.manifest["objects"]]

    def render(
        self, cameras: Sequence[dict[str, Any]], scale: int = 4, backend: str = "cpu"
    ) -> list[dict[str, np.ndarray]]:
        """Render the scan-time state from ``cameras`` (dicts: ``t_world_camera`` 4×4,
        ``intrinsics`` (fx, fy, cx, cy), ``width``, ``height``, optional ``name``) with
        ``scale``× supersampling. Returns per camera ``rgb`` uint8 [H, W, 3], ``depth`` float32
        [H, W] metres (0 = none), ``alpha`` float32 [H, W], ``labels`` uint16 [H, W].
        ``backend``: ``"cpu"`` (default), ``"wgpu"`` (any adapter, lavapipe included) or
        ``"auto"`` (a GPU when there is one, else the CPU renderer). Probing for an adapter
        loads the Vulkan drivers into the process; Mesa's lavapipe brings its own LLVM, which
        crashes a later ``import triton`` (torch.compile) in the same process — keep wgpu
        renders on CPU-only machines in a separate process from training."""
        prepared = [
            {
                **c,
                "t_world_camera": np.ascontiguousarray(c["t_world_camera"], dtype=np.float64),
                "intrinsics": [float(v) for v in c["intrinsics"]],
            }
            for c in cameras
        ]
        return self._inner.render(prepared, scale, backend)


def build(
    scan: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    use_masks: bool = True,
    density: float = 700.0,
    friction: float = 0.5,
    object_props: str | os.PathLike[str] | None = None,
    robot_splats: str | os.PathLike[str] | None = None,
    complete_robot: bool = True,
    fill_table: bool = True,
    progress: Callable[[str, int, int, str], None] | None = None,
    optimize: bool | int = False,
    holdout: int = 8,
    downscale: int = 1,
    fit_backend: str = "cpu",
) -> WorldModel:
    """Build the world model of ``scan`` into ``out`` (docs/world.md) and load it.

    ``object_props``: a TOML or JSON file of per-object friction, density or mass, restitution
    and ``fixed`` (``default`` for all). ``robot_splats``: a robot appearance asset from
    ``drema-cli robot`` to dress the robot with. ``complete_robot`` and ``fill_table`` switch
    the completion of unseen robot links and table parts. ``progress(stage, done, total,
    message)`` is called as the build goes. ``optimize`` fits every Gaussian to the scan's
    images (``True``: 300 iterations, an int: that many; docs/splats.md), keeping every
    ``holdout``-th view out and measuring it before and after (``manifest["build"]
    ["optimize"]``), at 1/``downscale`` of the views' resolution, compositing on
    ``fit_backend``: ``"cpu"``; ``"auto"``, wgpu on a GPU and the CPU otherwise; ``"wgpu"``,
    which takes lavapipe where there is no GPU. Both of the latter load the Vulkan driver into
    this process, and lavapipe's LLVM has crashed PyTorch's triton on import after it: ask for
    them on a GPU machine, or build with ``drema-cli``. It is off by default: it costs minutes
    where the rest of the build costs seconds. The GIL is released while it runs. Raises
    :class:`WorldError` naming the file and the problem."""
    iterations = None
    if optimize is True:
        iterations = 300
    elif optimize is not False and optimize is not None:
        iterations = int(optimize)
    _drema.build(
        os.fspath(scan),
        os.fspath(out),
        use_masks=use_masks,
        density=density,
        friction=friction,
        object_props=None if object_props is None else os.fspath(object_props),
        robot_splats=None if robot_splats is None else os.fspath(robot_splats),
        complete_robot=complete_robot,
        fill_table=fill_table,
        progress=progress,
        optimize=iterations,
        holdout=holdout,
        downscale=downscale,
        fit_backend=fit_backend,
    )
    return WorldModel.load(out)


def robot_surface(
    urdf: str | os.PathLike[str],
    spacing: float = 0.004,
    package_path: Sequence[str | os.PathLike[str]] = (),
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """The visual surface of every link of ``urdf`` as drema's build draws the robot where a
    scan did not see it (docs/world.md): samples about ``spacing`` metres apart.

    Returns ``(links, link_index uint32 [N], points float64 [N, 3] in each sample's link frame,
    metres, colors float64 [N, 3] in 0–1)``. ``package_path`` roots resolve ``package://``
    mesh URIs first. Raises :class:`WorldError` naming the file and the problem."""
    return _drema.robot_surface(os.fspath(urdf), spacing, [os.fspath(p) for p in package_path])


def generate(
    world: str | os.PathLike[str],
    demos: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    *,
    options: str = "",
    progress: Callable[[int, int, int], None] | None = None,
) -> dict[str, Any]:
    """Imagine every demo under every candidate transform (docs/generate.md) into ``out``.

    ``demos``: a demo file, a folder of ``*.mcap`` demos, or a list of files. ``options``: the
    text of a gen.toml (empty: the defaults). ``progress(done, total, accepted)`` is called after
    each candidate. Returns dataset.json as a dict. Raises :class:`DremaError` subclasses."""
    if isinstance(demos, (str, os.PathLike)):
        p = os.fspath(demos)
        files = (
            sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".mcap"))
            if os.path.isdir(p)
            else [p]
        )
    else:
        files = [os.fspath(d) for d in demos]
    text = _drema.generate(os.fspath(world), files, os.fspath(out), options, progress)
    return json.loads(text)
