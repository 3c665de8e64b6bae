"""drema: turn a few robot demonstrations into hundreds of verified new ones.

The heavy lifting is Rust (the ``drema._drema`` extension); this package re-exports it with
Python-friendly types. Every error drema raises derives from :class:`DremaError`.
"""

from __future__ import annotations

import json
import os
from typing import Any

from drema._drema import FORMAT_VERSION, DremaError, FormatError, __version__, inspect_json

__all__ = ["FORMAT_VERSION", "DremaError", "FormatError", "__version__", "inspect"]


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
