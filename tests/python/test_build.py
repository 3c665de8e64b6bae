"""`drema-cli build --splats`: Gaussians trained elsewhere (an INRIA 3DGS PLY written here with
plyfile, as gsplat, nerfstudio or brush would) are split into objects, background and robot by
multi-view mask voting; the world's PLY files are read back with plyfile."""

from __future__ import annotations

import json

import numpy as np
from conftest import drema_cli
from plyfile import PlyData, PlyElement


def obj_vertices(path):
    return np.array(
        [[float(x) for x in line.split()[1:4]] for line in open(path) if line.startswith("v ")]
    )


def write_inria(path, means, rng):
    n = len(means)
    fields = (
        [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
        + [(f"f_dc_{c}", "f4") for c in range(3)]
        + [(f"f_rest_{i}", "f4") for i in range(45)]
        + [("opacity", "f4")]
        + [(f"scale_{i}", "f4") for i in range(3)]
        + [(f"rot_{i}", "f4") for i in range(4)]
    )
    data = np.zeros(n, dtype=fields)
    data["x"], data["y"], data["z"] = means[:, 0], means[:, 1], means[:, 2]
    for c in range(3):
        data[f"f_dc_{c}"] = rng.normal(size=n)
    for i in range(45):
        data[f"f_rest_{i}"] = 0.05 * rng.normal(size=n)
    data["opacity"] = 2.0
    for i in range(3):
        data[f"scale_{i}"] = np.log(0.002)
    data["rot_0"] = 1.0
    PlyData([PlyElement.describe(data, "vertex")], text=False).write(str(path))


def test_trained_splats_are_split_by_mask_voting(tmp_path):
    scan = tmp_path / "scan.mcap"
    run = drema_cli(
        "tasks", "scan", "--task", "place_cube", "--views", "40",
        "--width", "200", "--height", "150", "--out", str(scan),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    # Where the objects are: the surfel build of the same scan.
    plain = tmp_path / "plain"
    run = drema_cli("build", str(scan), "-o", str(plain))
    assert run.returncode == 0, run.stderr
    manifest = json.loads((plain / "world.json").read_text())
    rng = np.random.default_rng(0)
    means, owner = [], []
    for o in manifest["objects"]:
        v = obj_vertices(plain / o["mesh"]) + np.array(o["pose"]["position"])
        v = v[v[:, 2] > 0.0015]  # not the hidden bottom face
        if not o["collidable"]:
            # A flat marker's mesh vertices are its outline: take points inside it instead.
            c = v.mean(axis=0)
            v = np.concatenate([c + f * (v - c) for f in (0.2, 0.4, 0.6, 0.8)])
        pick = v[rng.choice(len(v), size=min(300, len(v)), replace=False)]
        means.append(pick)
        owner += [o["name"]] * len(pick)
    # The table around the objects, away from them and from the robot base.
    table = np.column_stack(
        [rng.uniform(0.3, 0.75, 3000), rng.uniform(-0.35, 0.35, 3000), np.full(3000, 0.0005)]
    )
    centres = np.array([o["pose"]["position"] for o in manifest["objects"]])
    clear = np.min(np.linalg.norm(table[:, None, :2] - centres[None, :, :2], axis=2), axis=1) > 0.07
    table = table[clear]
    means.append(table)
    owner += ["background"] * len(table)
    # Inside the robot's base link.
    robot = np.column_stack(
        [rng.uniform(-0.03, 0.03, 200), rng.uniform(-0.03, 0.03, 200), rng.uniform(0.05, 0.12, 200)]
    )
    means.append(robot)
    owner += ["robot"] * len(robot)
    means = np.concatenate(means)
    owner = np.array(owner)
    trained = tmp_path / "trained.ply"
    write_inria(trained, means, rng)

    world = tmp_path / "world"
    run = drema_cli("build", str(scan), "--splats", str(trained), "-o", str(world))
    assert run.returncode == 0, run.stderr
    built = json.loads((world / "world.json").read_text())
    assert built["source"]["splats"] == str(trained)
    for o in built["objects"]:
        v = PlyData.read(str(world / o["gaussians"]))["vertex"]
        names = v.data.dtype.names
        assert len([n for n in names if n.startswith("f_rest_")]) == 45, "SH degree kept"
        got = np.stack([v["x"], v["y"], v["z"]], axis=1) + np.array(o["pose"]["position"])
        want = means[owner == o["name"]]
        # Nearly every Gaussian placed on the object is the object's, and nothing else is.
        assert len(got) >= 0.95 * len(want), (o["name"], len(got), len(want))
        assert len(got) <= len(want), (o["name"], len(got), len(want))
    bg = PlyData.read(str(world / built["background"]))["vertex"]
    assert len(bg.data) >= 0.98 * (owner == "background").sum()
    rb = PlyData.read(str(world / built["robot"]["gaussians"]))["vertex"]
    # Every trained Gaussian on the robot is the robot's (at its base: links 0 and 1), and the
    # links the trained cloud does not cover are completed from the URDF's visual geometry.
    coverage = built["robot"]["link_coverage"]
    assert sum(c["seen_gaussians"] for c in coverage) == (owner == "robot").sum()
    assert len(rb.data) == sum(c["seen_gaussians"] + c["urdf_gaussians"] for c in coverage)
    hand = next(c for c in coverage if c["link"] == "panda_hand")
    assert hand["seen_gaussians"] == 0 and hand["urdf_gaussians"] > 1000
    # Robot Gaussians are stored in their link's frame, labelled with the link index.
    assert set(np.unique(rb["label"])) <= set(range(len(built["robot"]["links"])))
