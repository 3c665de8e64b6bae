"""Type stubs of the Rust extension module (see the wrappers in drema/__init__.py)."""

from collections.abc import Callable
from typing import Any

__version__: str
FORMAT_VERSION: str

class DremaError(Exception): ...
class FormatError(DremaError): ...
class WorldError(DremaError): ...
class SimError(DremaError): ...

def inspect_json(path: str) -> str: ...
def read_episode(path: str) -> dict[str, Any]: ...

class WorldModel:
    @staticmethod
    def load(path: str) -> WorldModel: ...
    def manifest_json(self) -> str: ...
    def render(
        self, cameras: list[dict[str, Any]], scale: int = 4, backend: str = "cpu"
    ) -> list[dict[str, Any]]: ...

def build(
    scan: str,
    out: str,
    *,
    use_masks: bool = True,
    density: float = 700.0,
    friction: float = 0.5,
    object_props: str | None = None,
    robot_splats: str | None = None,
    complete_robot: bool = True,
    fill_table: bool = True,
    progress: Callable[[str, int, int, str], None] | None = None,
    optimize: int | None = None,
    holdout: int = 8,
    downscale: int = 1,
    fit_backend: str = "cpu",
) -> str: ...
def robot_surface(
    urdf: str, spacing: float = 0.004, package_path: list[str] = ...
) -> tuple[list[str], Any, Any, Any]: ...
def generate(
    world: str,
    demos: list[str],
    out: str,
    options_toml: str = "",
    progress: Callable[[int, int, int], None] | None = None,
) -> str: ...
def tasks_record(
    task: str, out: str, episodes: int = 1, seed: int = 0, size: int = 128
) -> list[str]: ...
def tasks_scan(task: str, out: str, seed: int = 0, variation: int = 0) -> None: ...
def tasks_evaluate(
    task: str,
    policy: Callable[[dict[str, Any]], dict[str, Any] | None],
    episodes: int = 10,
    seed: int = 1000,
    placement: str = "id",
    max_keyframes: int = 12,
    size: int = 128,
) -> str: ...
def tasks_instance(
    task: str, variation: int, seed: int, placement: str = "id"
) -> dict[str, Any]: ...
def tasks_check(
    task: str, variation: int, seed: int, placement: str, poses: dict[str, Any]
) -> str | None: ...
def tasks_rig(size: int = 128) -> list[dict[str, Any]]: ...
