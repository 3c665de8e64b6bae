"""drema's Gaussian PLY files against plyfile, a PLY reader and writer drema did not write."""

from __future__ import annotations

import json

import numpy as np
from conftest import cargo
from plyfile import PlyData, PlyElement


def test_plyfile_reads_the_inria_layout_drema_writes(tmp_path):
    path = tmp_path / "cloud.ply"
    run = cargo("run", "-q", "-p", "drema-e2e", "--example", "splat_ply", "--", "write", str(path))
    assert run.returncode == 0, run.stderr
    dumped = cargo(
        "run", "-q", "-p", "drema-e2e", "--example", "splat_ply", "--", "dump", str(path)
    )
    values = json.loads(dumped.stdout)
    v = PlyData.read(str(path))["vertex"]
    names = v.data.dtype.names
    assert names[:9] == ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")
    assert [n for n in names if n.startswith("f_rest_")] == [f"f_rest_{i}" for i in range(45)]
    assert names[-9:] == (
        "opacity",
        "scale_0",
        "scale_1",
        "scale_2",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
        "label",
    )
    n = len(v.data)
    assert n == 7
    means = np.stack([v["x"], v["y"], v["z"]], axis=1)
    np.testing.assert_array_equal(means, np.array(values["means"], dtype=np.float32))
    # rot_0..3 are w, x, y, z in the file; drema's dump is x, y, z, w.
    rot = np.stack([v["rot_1"], v["rot_2"], v["rot_3"], v["rot_0"]], axis=1)
    np.testing.assert_array_equal(rot, np.array(values["rotations"], dtype=np.float32))
    sh = np.array(values["sh"], dtype=np.float32).reshape(n, 16, 3)
    np.testing.assert_array_equal(np.stack([v[f"f_dc_{c}"] for c in range(3)], 1), sh[:, 0])
    # f_rest is channel-major: f_rest[c * 15 + (k - 1)].
    rest = np.stack([v[f"f_rest_{i}"] for i in range(45)], axis=1).reshape(n, 3, 15)
    np.testing.assert_array_equal(rest.transpose(0, 2, 1), sh[:, 1:])
    np.testing.assert_array_equal(v["opacity"], np.array(values["opacity_logits"], np.float32))
    np.testing.assert_array_equal(v["label"], np.array(values["labels"], np.uint16))


def test_drema_reads_plyfile_written_3dgs_and_2dgs(tmp_path):
    rng = np.random.default_rng(0)
    for scales, kind in ((3, "Gaussian3d"), (2, "Surfel2d")):
        n = 11
        fields = (
            [
                ("x", "f4"),
                ("y", "f4"),
                ("z", "f4"),
                ("f_dc_0", "f4"),
                ("f_dc_1", "f4"),
                ("f_dc_2", "f4"),
            ]
            + [(f"f_rest_{i}", "f4") for i in range(9)]
            + [("opacity", "f4")]
            + [(f"scale_{i}", "f4") for i in range(scales)]
            + [(f"rot_{i}", "f4") for i in range(4)]
        )
        data = np.zeros(n, dtype=fields)
        for name, _ in fields:
            data[name] = rng.normal(size=n).astype(np.float32)
        path = tmp_path / f"{kind}.ply"
        PlyData([PlyElement.describe(data, "vertex")]).write(str(path))
        run = cargo(
            "run", "-q", "-p", "drema-e2e", "--example", "splat_ply", "--", "dump", str(path)
        )
        assert run.returncode == 0, run.stderr
        got = json.loads(run.stdout)
        assert got["kind"] == kind and got["sh_degree"] == 1
        np.testing.assert_array_equal(
            np.array(got["means"], np.float32), np.stack([data["x"], data["y"], data["z"]], 1)
        )
        q = np.stack([data["rot_1"], data["rot_2"], data["rot_3"], data["rot_0"]], 1)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        np.testing.assert_allclose(np.array(got["rotations"]), q, atol=1e-6)
        sh = np.array(got["sh"], np.float32).reshape(n, 4, 3)
        rest = np.stack([data[f"f_rest_{i}"] for i in range(9)], 1).reshape(n, 3, 3)
        np.testing.assert_array_equal(sh[:, 1:], rest.transpose(0, 2, 1))
        scales_got = np.array(got["log_scales"], np.float32)[:, :scales]
        np.testing.assert_array_equal(
            scales_got, np.stack([data[f"scale_{i}"] for i in range(scales)], 1)
        )
    # ASCII PLYs too.
    data = np.zeros(
        2,
        dtype=[
            (k, "f4")
            for k in (
                "x",
                "y",
                "z",
                "f_dc_0",
                "f_dc_1",
                "f_dc_2",
                "opacity",
                "scale_0",
                "scale_1",
                "scale_2",
                "rot_0",
                "rot_1",
                "rot_2",
                "rot_3",
            )
        ],
    )
    data["rot_0"] = 1.0
    data["x"] = [0.25, -1.5]
    path = tmp_path / "ascii.ply"
    PlyData([PlyElement.describe(data, "vertex")], text=True).write(str(path))
    got = json.loads(
        cargo(
            "run", "-q", "-p", "drema-e2e", "--example", "splat_ply", "--", "dump", str(path)
        ).stdout
    )
    assert [m[0] for m in got["means"]] == [0.25, -1.5]


def test_drema_decodes_supersplat_compressed_ply_like_splat_transform(tmp_path):
    """splat-transform (PlayCanvas) compresses a degree-3 cloud; drema's decoding of the
    compressed.ply equals splat-transform's own decompression, value for value."""
    import os
    import subprocess

    tool = os.environ.get("DREMA_SPLAT_TRANSFORM", "splat-transform")
    rng = np.random.default_rng(2)
    n = 700  # three chunks of 256
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(45)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    data = np.zeros(n, dtype=[(k, "f4") for k in names])
    for k in names:
        data[k] = rng.normal(size=n) * 0.3
    for k in ("scale_0", "scale_1", "scale_2"):
        data[k] = -4 + rng.normal(size=n) * 0.5
    src, packed, back = (tmp_path / "in.ply", tmp_path / "c.compressed.ply", tmp_path / "back.ply")
    PlyData([PlyElement.describe(data, "vertex")]).write(str(src))
    for a, b in ((src, packed), (packed, back)):
        subprocess.run([tool, "-w", str(a), str(b)], check=True, capture_output=True)
    run = cargo("run", "-q", "-p", "drema-e2e", "--example", "splat_ply", "--", "dump", str(packed))
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout)
    v = PlyData.read(str(back))["vertex"]
    assert got["sh_degree"] == 3 and len(got["means"]) == n
    np.testing.assert_array_equal(
        np.array(got["means"], np.float32), np.stack([v["x"], v["y"], v["z"]], 1)
    )
    np.testing.assert_array_equal(
        np.array(got["log_scales"], np.float32), np.stack([v[f"scale_{i}"] for i in range(3)], 1)
    )
    q = np.stack([v["rot_1"], v["rot_2"], v["rot_3"], v["rot_0"]], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    err = np.minimum(
        np.abs(np.array(got["rotations"]) - q).max(1), np.abs(np.array(got["rotations"]) + q).max(1)
    )
    assert err.max() < 1e-6
    sh = np.array(got["sh"], np.float32).reshape(n, 16, 3)
    np.testing.assert_allclose(sh[:, 0], np.stack([v[f"f_dc_{c}"] for c in range(3)], 1), atol=1e-6)
    rest = np.stack([v[f"f_rest_{i}"] for i in range(45)], 1).reshape(n, 3, 15)
    np.testing.assert_allclose(sh[:, 1:], rest.transpose(0, 2, 1), atol=1e-6)
    np.testing.assert_allclose(np.array(got["opacity_logits"]), v["opacity"], atol=1e-5)
