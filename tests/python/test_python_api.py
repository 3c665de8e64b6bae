"""The Python API over the Rust crates: episodes as numpy arrays with the values Rust wrote,
world models, build and generate from Python on the sample, the reference tasks with a Python
policy, error mapping, and the PyTorch dataset and trainer."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import drema
import drema.tasks
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader


def quat_to_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def assert_matrix(m, pose, tol=1e-9):
    np.testing.assert_allclose(m[:3, 3], pose["position"], atol=tol)
    np.testing.assert_allclose(m[:3, :3], quat_to_matrix(pose["orientation"]), atol=1e-6)


def test_an_episode_written_by_rust_reads_with_identical_values(reference_episode):
    path, expected = reference_episode
    ep = drema.read_episode(path)
    assert ep.metadata["task"] == expected["metadata"]["task"]
    assert ep.instruction == expected["metadata"]["instruction"]
    assert ep.robot_urdf == expected["robot_urdf"]
    assert ep.keyframe_t_world_tcp.shape == (len(expected["keyframes"]), 4, 4)
    for i, k in enumerate(expected["keyframes"]):
        assert ep.keyframe_time_ns[i] == k["time_ns"]
        assert bool(ep.keyframe_gripper_open[i]) == k["gripper_open"]
        assert bool(ep.keyframe_ignore_collisions[i]) == k["ignore_collisions"]
        assert_matrix(ep.keyframe_t_world_tcp[i], k["ee_pose"])
        for name, pose in k["objects"].items():
            assert_matrix(ep.keyframe_objects[name][i], pose)
    steps = expected["steps"]
    assert ep.joint_names == steps[0]["joints"]["names"]
    np.testing.assert_array_equal(ep.step_time_ns, [s["time_ns"] for s in steps])
    np.testing.assert_allclose(
        ep.joint_positions, [s["joints"]["positions"] for s in steps], atol=1e-12
    )
    for camera, observations in expected["cameras"].items():
        stream = ep.cameras[camera]
        n, h, w = len(observations), observations[0]["height"], observations[0]["width"]
        assert stream.rgb.shape == (n, h, w, 3) and stream.rgb.dtype == np.uint8
        assert stream.depth.shape == (n, h, w) and stream.depth.dtype == np.float32
        assert stream.mask.dtype == np.uint16
        for i, o in enumerate(observations):
            np.testing.assert_array_equal(stream.rgb[i].ravel(), o["rgb"])
            np.testing.assert_allclose(stream.depth[i].ravel(), o["depth"], atol=1e-6)
            np.testing.assert_array_equal(stream.mask[i].ravel(), o["mask"])
            k = o["k"]
            np.testing.assert_allclose(stream.intrinsics[i], [k[0], k[4], k[2], k[5]])
            assert_matrix(stream.t_world_camera[i], o["t_world_camera"])
            assert stream.time_ns[i] == o["time_ns"]
    # The arrays own Rust's buffers: they are plain writable C-contiguous numpy arrays.
    assert ep.cameras[next(iter(expected["cameras"]))].rgb.flags["C_CONTIGUOUS"]


@pytest.fixture(scope="session")
def sample_dataset(tmp_path_factory):
    """The sample path from Python: record a demo, scan, build, generate (small settings)."""
    root = tmp_path_factory.mktemp("sample")
    demos = drema.tasks.record("slide_block", root / "demos", episodes=1, seed=0, size=32)
    drema.tasks.scan("slide_block", root / "scan.mcap", seed=0)
    stages = []
    world = drema.build(
        root / "scan.mcap", root / "world", progress=lambda s, d, t, m: stages.append(s)
    )
    assert stages[0] == "views" and stages[-1] == "coverage"
    events = []
    manifest = drema.generate(
        root / "world",
        demos,
        root / "dataset",
        # 32×32 images: the radius depth filter (16 neighbours within 5 cm) needs ≥ 128².
        options='supersample = 1\ndepth_filter = "gradient"\n'
        '[candidates]\nkind = "random"\ncount = 3\n',
        progress=lambda done, total, accepted: events.append((done, total, accepted)),
    )
    return root, world, manifest, events


def test_an_optimised_world_is_built_measured_and_generated_from(sample_dataset, tmp_path):
    """``drema.build(optimize=N)``: the held-out views get closer to the scan, the manifest
    says so, and ``generate`` takes the optimised world as it takes any other."""
    root, _, _, _ = sample_dataset
    stages = []
    world = drema.build(
        root / "scan.mcap",
        tmp_path / "world",
        optimize=60,
        progress=lambda s, d, t, m: stages.append(s),
    )
    assert "optimize" in stages and stages[-1] == "coverage"
    o = world.manifest["build"]["optimize"]
    assert o["iterations"] == 60 and o["sh_degree"] == 3 and o["held_out_views"] > 0
    assert o["compositor"] == "CPU", o  # the default fit_backend
    assert o["after"]["psnr"] > o["before"]["psnr"] + 0.3, o
    assert o["after"]["ssim"] > o["before"]["ssim"], o
    demos = sorted((root / "demos").glob("*.mcap"))
    manifest = drema.generate(
        tmp_path / "world",
        demos,
        tmp_path / "dataset",
        options='supersample = 1\ndepth_filter = "gradient"\n'
        '[candidates]\nkind = "random"\ncount = 2\n',
    )
    assert any(r["accepted"] for r in manifest["candidates"]), manifest["candidates"]
    with pytest.raises(drema.DremaError, match="downscale"):
        drema.build(root / "scan.mcap", tmp_path / "bad", optimize=1, downscale=0)
    with pytest.raises(drema.DremaError, match="backend"):
        drema.build(root / "scan.mcap", tmp_path / "bad", optimize=1, fit_backend="tpu")


def test_build_and_generate_from_python_on_the_sample(sample_dataset):
    root, world, manifest, events = sample_dataset
    assert world.objects[0] == "block"
    assert manifest["format"] == "drema.dataset" and len(manifest["candidates"]) == 4
    assert events[-1][:2] == (4, 4)
    accepted = [r for r in manifest["candidates"] if r["accepted"]]
    assert accepted, manifest["candidates"]
    ep = drema.read_episode(root / "dataset" / accepted[0]["file"])
    assert ep.metadata["source_demo"] == "slide_block_000000.mcap"
    assert (root / "dataset" / "report.md").is_file()
    # The world renders from a demo camera.
    front = ep.cameras["front"]
    cam = {
        "t_world_camera": front.t_world_camera[0],
        "intrinsics": front.intrinsics[0],
        "width": 32,
        "height": 32,
    }
    out = world.render([cam], scale=1)[0]
    assert out["rgb"].shape == (32, 32, 3) and out["rgb"].dtype == np.uint8
    assert out["labels"].dtype == np.uint16 and (out["labels"] == 1).any()
    assert 0.5 < out["alpha"].mean() <= 1.0
    with pytest.raises(drema.DremaError, match="unknown render backend"):
        world.render([cam], backend="vulkan")
    # The wgpu backend (lavapipe on CI) renders the same world within rounding. In a child
    # process: lavapipe's LLVM in this one would crash torch's triton import later on.
    script = (
        "import sys, numpy as np, drema\n"
        "w = drema.WorldModel.load(sys.argv[1])\n"
        "cam = dict(t_world_camera=np.load(sys.argv[2]), intrinsics=[float(v) for v in "
        "sys.argv[3].split(',')], width=32, height=32)\n"
        "cpu = w.render([cam], scale=1, backend='cpu')[0]\n"
        "gpu = w.render([cam], scale=1, backend='wgpu')[0]\n"
        "assert (gpu['labels'] == cpu['labels']).mean() > 0.999\n"
        "assert np.abs(gpu['alpha'] - cpu['alpha']).max() < 1e-3\n"
        "assert np.abs(gpu['rgb'].astype(int) - cpu['rgb']).max() <= 1\n"
    )
    np.save(root / "cam.npy", np.asarray(cam["t_world_camera"]))
    k = ",".join(str(float(v)) for v in cam["intrinsics"])
    run = subprocess.run(
        [sys.executable, "-c", script, str(root / "world"), str(root / "cam.npy"), k],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr


def test_keyframe_dataset_batches_with_two_workers(sample_dataset):
    from drema.torch import KeyframeDataset

    root = sample_dataset[0]
    data = KeyframeDataset(root / "dataset", cameras=["front", "wrist"])
    accepted = [r for r in sample_dataset[2]["candidates"] if r["accepted"]]
    assert len(data) == 4 * len(accepted)
    batch = next(iter(DataLoader(data, batch_size=3, num_workers=2)))
    assert batch["rgb"].shape == (3, 2, 3, 32, 32) and batch["rgb"].dtype == torch.float32
    assert batch["depth"].shape == (3, 2, 1, 32, 32)
    assert batch["points"].shape == (3, 2, 3, 32, 32)
    assert batch["observation.images.front"].shape == (3, 3, 32, 32)
    assert batch["observation.state"].shape == (3, 10) and batch["action"].shape == (3, 9)
    assert batch["task"][0] == "slide the block to the red target"
    assert 0.0 <= float(batch["rgb"].min()) and float(batch["rgb"].max()) <= 1.0
    # The action is the keyframe: unit quaternion, 0/1 flags; the points lie in the world (the
    # table is at z = 0, the front camera looks at it from 0.75 m up).
    q = batch["action"][:, 3:7]
    assert torch.allclose(q.norm(dim=1), torch.ones(3), atol=1e-5)
    assert set(batch["action"][:, 7].tolist()) <= {0.0, 1.0}
    z = batch["points"][0, 0, 2]
    assert float(z[z != 0].min()) > -0.01 and float(z.max()) < 1.0


def test_keyframe_dataset_joins_folders_and_filters_transform_kinds(sample_dataset):
    from drema.torch import KeyframeDataset, episode_files, transform_kind

    root, _, manifest, _ = sample_dataset
    accepted = [r for r in manifest["candidates"] if r["accepted"]]
    both = KeyframeDataset([root / "demos", root / "dataset"])
    assert len(both.files) == 1 + len(accepted)
    assert both.files[0].startswith(str(root / "demos"))
    identity = episode_files(root / "dataset", kinds=["identity"])
    expected = [r["file"] for r in accepted if transform_kind(r["transform"]) == "identity"]
    assert [f.rsplit("/", 2)[-2] + "/" + f.rsplit("/", 1)[-1] for f in identity] == expected
    assert transform_kind({"kind": "environment", "yaw": 0.0}) == "translation"
    assert transform_kind({"kind": "environment", "yaw": 0.3}) == "environment_rotation"
    with pytest.raises(ValueError, match="unknown transform kind"):
        episode_files(root / "dataset", kinds=["shear"])
    empty = root / "empty"
    empty.mkdir(exist_ok=True)
    with pytest.raises(drema.DremaError, match="empty: no episodes"):
        KeyframeDataset([empty])


def test_two_training_steps_are_finite_and_the_loss_falls_on_a_tiny_set(sample_dataset, tmp_path):
    import drema.train

    root = sample_dataset[0]
    losses = drema.train.train(
        root / "dataset", tmp_path / "policy.pt", steps=2, batch_size=16, workers=0, log_every=0
    )
    assert len(losses) == 2 and all(math.isfinite(v) for v in losses)
    assert losses[1] < losses[0], losses
    # The CLI trains, saves a checkpoint, and the evaluator runs it closed-loop.
    ckpt = tmp_path / "cli.pt"
    run = subprocess.run(
        [sys.executable, "-m", "drema.train", "--dataset", str(root / "dataset"),
         "--steps", "3", "--out", str(ckpt)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    run = subprocess.run(
        [sys.executable, "-m", "drema.eval", "--checkpoint", str(ckpt), "--task", "slide_block",
         "--episodes", "1", "--max-keyframes", "2"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "slide_block: success rate" in run.stdout


def test_the_heatmap_policy_trains_from_the_dataset_and_runs_closed_loop(sample_dataset, tmp_path):
    import drema.train

    root = sample_dataset[0]
    losses = drema.train.train(
        root / "dataset", tmp_path / "heat.pt", steps=3, batch_size=16, workers=0,
        log_every=0, policy="heatmap",
    )  # fmt: skip
    assert len(losses) == 3 and all(math.isfinite(v) for v in losses)
    assert losses[2] < losses[0], losses
    run = subprocess.run(
        [sys.executable, "-m", "drema.eval", "--checkpoint", str(tmp_path / "heat.pt"),
         "--task", "slide_block", "--episodes", "1", "--max-keyframes", "2"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "slide_block: success rate" in run.stdout
    with pytest.raises(ValueError, match="unknown policy"):
        drema.train.train(root / "dataset", steps=1, policy="perceiver")


def test_a_python_policy_runs_closed_loop_and_its_errors_come_back():
    calls = []

    def hold_still(obs):
        calls.append(obs)
        if obs["keyframe_index"] >= 1:
            return None
        return {"t_world_tcp": obs["t_world_tcp"], "gripper_open": True}

    result = drema.tasks.evaluate(hold_still, "slide_block", episodes=1, size=32)
    assert result["success_rate"] == 0.0 and len(calls) == 2
    assert calls[0]["cameras"]["front"]["rgb"].shape == (1, 32, 32, 3)
    assert calls[0]["t_world_tcp"].shape == (4, 4)

    def broken(obs):
        raise ValueError("policy exploded")

    with pytest.raises(ValueError, match="policy exploded"):
        drema.tasks.evaluate(broken, "slide_block", episodes=1, size=32)


def test_errors_are_drema_exceptions_naming_the_problem(tmp_path):
    with pytest.raises(drema.FormatError, match="absent.mcap"):
        drema.read_episode(tmp_path / "absent.mcap")
    with pytest.raises(drema.WorldError, match="world.json"):
        drema.WorldModel.load(tmp_path)
    with pytest.raises(drema.DremaError, match="unknown task"):
        drema.tasks.record("fly", tmp_path)
    (tmp_path / "d").mkdir()
    with pytest.raises(drema.DremaError, match="options"):
        drema.generate(tmp_path / "w", [], tmp_path / "o", options="supersampel = 3")
    for e in (drema.FormatError, drema.WorldError, drema.SimError):
        assert issubclass(e, drema.DremaError)
    assert json.loads(json.dumps({"ok": True}))


def test_robot_appearance_asset_and_object_properties_from_python(sample_dataset, tmp_path):
    """`drema-cli robot` writes an asset that plyfile reads as a 3DGS PLY; `drema.build` takes it
    and a properties file."""
    from conftest import drema_cli
    from plyfile import PlyData

    root = sample_dataset[0]
    asset = tmp_path / "panda.ply"
    run = drema_cli("robot", str(root / "scan.mcap"), "-o", str(asset))
    assert run.returncode == 0, run.stderr
    assert "panda_hand" in run.stdout
    ply = PlyData.read(str(asset))
    vertex = ply["vertex"]
    names = {p.name for p in vertex.properties}
    assert {"x", "f_dc_0", "opacity", "scale_0", "rot_0", "label"} <= names
    links = [c.split(" ", 2)[2] for c in ply.comments if c.startswith("drema.robot_link ")]
    assert "panda_hand" in links and "panda_leftfinger" in links
    assert int(vertex["label"].max()) < len(links)
    props = tmp_path / "props.toml"
    props.write_text("[default]\nfriction = 0.9\n[block]\nmass = 0.25\n")
    drema.build(root / "scan.mcap", tmp_path / "world", object_props=props, robot_splats=asset)
    manifest = json.loads((tmp_path / "world" / "world.json").read_text())
    block = next(o for o in manifest["objects"] if o["name"] == "block")
    assert block["mass"] == 0.25 and block["friction"] == 0.9
    hand = next(c for c in manifest["robot"]["link_coverage"] if c["link"] == "panda_hand")
    assert hand["seen_fraction"] > 0.9, hand
    props.write_text("[block]\nmass = -1\n")
    with pytest.raises(drema.DremaError, match="props.toml"):
        drema.build(root / "scan.mcap", tmp_path / "world2", object_props=props)
