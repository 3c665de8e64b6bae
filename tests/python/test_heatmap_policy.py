"""The top-down heatmap policy (drema.heatmap): its grid fusion, its action coding, the
translation equivariance of its heatmap, and that it learns where to go."""

from __future__ import annotations

import math

import torch
from drema.heatmap import (
    Augmentation,
    HeatmapPolicy,
    TopDownGrid,
    augment,
    decode_action,
    encode_action,
    euler_to_quaternion,
    heatmap_loss,
    quaternion_to_euler,
    top_down,
)


def test_euler_angles_round_trip_and_match_urdf_rpy():
    torch.manual_seed(0)
    e = torch.rand(100, 3) * torch.tensor([2 * math.pi, 3.0, 2 * math.pi]) - torch.tensor(
        [math.pi, 1.5, math.pi]
    )
    q = euler_to_quaternion(e)
    assert torch.allclose(q.norm(dim=1), torch.ones(100), atol=1e-6)
    back = euler_to_quaternion(quaternion_to_euler(q))
    assert torch.allclose((back * q).sum(1).abs(), torch.ones(100), atol=1e-5)
    # A yaw of 90°: x → y.
    q = euler_to_quaternion(torch.tensor([[0.0, 0.0, math.pi / 2]]))
    assert torch.allclose(q, torch.tensor([[0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)]]), atol=1e-6)


def test_actions_come_back_within_their_bins():
    grid = TopDownGrid()
    torch.manual_seed(1)
    n = 200
    position = torch.stack(
        [torch.rand(n) * 0.9, torch.rand(n) * 0.9 - 0.45, torch.rand(n) * 0.45], dim=1
    )
    euler = torch.stack(
        [torch.rand(n) * 6 - 3, torch.rand(n) * 2.8 - 1.4, torch.rand(n) * 6 - 3], dim=1
    )
    flags = (torch.rand(n, 2) > 0.5).float()
    action = torch.cat([position, euler_to_quaternion(euler), flags], dim=1)
    t = encode_action(action, grid)
    back = decode_action(t["cell"], t["height"], t["rotation"], t["flags"], grid)
    dx, dy = grid.cell_size()
    assert ((back[:, 0] - action[:, 0]).abs() <= dx / 2 + 1e-6).all()
    assert ((back[:, 1] - action[:, 1]).abs() <= dy / 2 + 1e-6).all()
    dz = (grid.z1 - grid.z0) / grid.height_bins
    assert ((back[:, 2] - action[:, 2]).abs() <= dz / 2 + 1e-6).all()
    angle = 2 * torch.acos((back[:, 3:7] * action[:, 3:7]).sum(1).abs().clamp(max=1))
    assert angle.max() < math.radians(8), math.degrees(angle.max())
    assert torch.equal(back[:, 7:], flags)


def test_the_rotations_experts_use_come_back_exactly():
    """PerAct's coding: the nearest multiple of 5°, decoded as that multiple. A top-down grasp
    (roll 180°) with a yaw of 0° or ±90°, and an upright or sideways hand, are exact; the old
    bin-centre coding tilted every top-down keyframe by about 3.5°."""
    from drema.heatmap import bin_angles, rotation_bins

    grid = TopDownGrid()
    d = math.radians
    angles = [0.0, 90.0, -90.0, 180.0, -180.0]
    euler = torch.tensor(
        [[d(r), d(p), d(y)] for r in angles for p in (0.0, 90.0 - 1e-4) for y in angles]
    )
    bins = rotation_bins(euler)
    assert ((bins >= 0) & (bins < 72)).all()
    # 180° and −180° are one angle and one bin (bin 0 = −180°).
    assert rotation_bins(torch.tensor([d(180.0)])).item() == 0
    assert rotation_bins(torch.tensor([d(-180.0)])).item() == 0
    assert rotation_bins(torch.tensor([0.0])).item() == 36
    back = bin_angles(bins)
    wrapped = torch.remainder(back - euler + math.pi, 2 * math.pi) - math.pi
    assert wrapped.abs().max() < 1e-3, wrapped.abs().max()
    # Whole keyframes: TCP pointing down, yawed by 0°, ±90°, 180°; rotation error ~0.
    q = euler_to_quaternion(torch.tensor([[math.pi, 0.0, d(y)] for y in angles]))
    action = torch.cat([torch.full((5, 3), 0.3), q, torch.ones(5, 2)], dim=1)
    t = encode_action(action, grid)
    out = decode_action(t["cell"], t["height"], t["rotation"], t["flags"], grid)
    dot = (out[:, 3:7] * q).sum(1).abs().clamp(max=1)
    assert (2 * torch.acos(dot)).max() < 1e-3, torch.rad2deg(2 * torch.acos(dot))
    # Any angle is within half a bin (2.5°) of its code.
    e = torch.rand(1000, 3) * 2 * math.pi - math.pi
    err = torch.remainder(bin_angles(rotation_bins(e)) - e + math.pi, 2 * math.pi) - math.pi
    assert err.abs().max() <= d(2.5) + 1e-6


def test_the_grid_keeps_the_highest_point_of_each_cell_and_its_colour():
    grid = TopDownGrid(cells=8)
    # One camera, three points: two in one cell (the higher is red), one elsewhere.
    points = torch.tensor([[0.05, -0.40, 0.02], [0.06, -0.41, 0.10], [0.50, 0.10, 0.05]])
    rgb = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    as_image = lambda v: v.T.reshape(1, 1, 3, 1, 3)  # noqa: E731 — [B, C, 3, H, W]
    out = top_down(as_image(rgb), as_image(points), grid)
    assert out.shape == (1, 5, 8, 8)
    assert torch.isclose(out[0, 0, 0, 0], torch.tensor(0.10))
    assert torch.equal(out[0, 1:4, 0, 0], torch.tensor([1.0, 0.0, 0.0]))
    i, j = int(0.50 / 0.1125), int((0.10 + 0.45) / 0.1125)
    assert torch.isclose(out[0, 0, i, j], torch.tensor(0.05))
    assert out[0, 4].sum() == 2  # two occupied cells, the rest empty


def test_the_augmentation_moves_the_scene_and_the_keyframe_together():
    # A 3 × 3 cell object, and a top-down keyframe (roll 180°, yaw 30°) at its centre: after
    # any roto-translation the keyframe's cell is occupied and the object stays around it
    # (nearest-cell resampling moves each cell's content by at most 0.71 cells).
    grid = TopDownGrid(x0=0.0, x1=0.8, y0=-0.4, y1=0.4, cells=32)
    x = torch.zeros(64, 5, 32, 32)
    i, j = 12, 20
    x[:, :, i - 1 : i + 2, j - 1 : j + 2] = torch.tensor([0.05, 1.0, 0.0, 0.0, 1.0])[:, None, None]
    centre = grid.centre_of(torch.tensor(i * 32 + j))
    q = euler_to_quaternion(torch.tensor([math.pi, 0.0, math.radians(30)]))
    action = torch.cat([centre, torch.tensor([0.05]), q, torch.tensor([1.0, 0.0])])
    action = action.expand(64, 9).clone()
    out, moved = augment(x, action, grid, Augmentation(180, 0.1), torch.Generator().manual_seed(1))
    target = encode_action(moved, grid)
    occupied = out[:, 4].flatten(1)
    assert torch.equal(occupied.gather(1, target["cell"][:, None]), torch.ones(64, 1))
    cells = grid.centre_of(torch.arange(32 * 32))
    far = (cells[None] - moved[:, None, :2]).norm(dim=-1) > 3 * grid.cell_size()[0]
    assert not (occupied.bool() & far).any()
    assert occupied.sum(1).min() >= 7 and occupied.sum(1).max() <= 12
    assert torch.allclose(out[:, :4].flatten(2).amax(2), torch.tensor([0.05, 1.0, 0.0, 0.0]))
    assert (moved[:, :2] - action[:, :2]).norm(dim=1).max() > 0.2  # the draws moved it
    e = quaternion_to_euler(moved[:, 3:7])
    assert torch.allclose(e[:, 0].abs(), torch.full((64,), math.pi), atol=1e-4)
    assert torch.allclose(e[:, 1], torch.zeros(64), atol=1e-4)
    # Without shift, the yaw turns by the angle the keyframe's position turned about the
    # grid's centre.
    _, moved2 = augment(x, action, grid, Augmentation(180, 0.0), torch.Generator().manual_seed(2))
    mid = torch.tensor([0.4, 0.0])
    before = torch.atan2(*(action[:, :2] - mid).flip(-1).unbind(-1))
    after = torch.atan2(*(moved2[:, :2] - mid).flip(-1).unbind(-1))
    turned = torch.remainder(after - before + math.pi, 2 * math.pi) - math.pi
    yaw = quaternion_to_euler(moved2[:, 3:7])[:, 2]
    expected = torch.remainder(math.radians(30) + turned + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(torch.cos(yaw - expected), torch.ones(64), atol=1e-5)
    assert turned.abs().max() > 1.0  # the draws did turn the scene
    # No augmentation is the identity.
    same, kept = augment(x, action, grid, Augmentation(), torch.Generator().manual_seed(0))
    assert torch.equal(same, x) and torch.allclose(kept, action)


def test_a_translated_scene_gives_a_translated_heatmap():
    torch.manual_seed(2)
    policy = HeatmapPolicy(cond_dim=4, grid=TopDownGrid(cells=32), width=32).eval()
    scene = torch.zeros(1, 5, 32, 32)
    scene[0, :, 8:12, 6:10] = torch.rand(5, 4, 4)
    moved = torch.roll(scene, shifts=(8, 12), dims=(2, 3))
    state = torch.zeros(1, 4)
    with torch.no_grad():
        a = policy(scene, state)["cell"].view(32, 32)
        b = policy(moved, state)["cell"].view(32, 32)
        empty = policy(torch.zeros_like(scene), state)["cell"].view(32, 32)
    # Around the object the heatmap moves with it, 8 and 12 cells on; what differs is the
    # zero padding at the borders, seen through the bottleneck, and it is small next to what
    # the object itself does to the heatmap.
    effect = (a[4:16, 2:14] - empty[4:16, 2:14]).abs().max()
    mismatch = (a[4:16, 2:14] - b[12:24, 14:26]).abs().max()
    assert mismatch < 0.1 * effect, (mismatch, effect)


def block_scenes(n, grid):
    """``n`` grids [n, 5, G, G] each with one orange block cell somewhere on the table, and
    the top-down keyframe actions [n, 9] that go to it."""
    g = grid.cells
    block = torch.stack([torch.rand(n) * 0.7 + 0.1, torch.rand(n) * 0.7 - 0.35], dim=1)
    x = torch.zeros(n, 5, g, g)
    cells = grid.cell_of(block)
    i, j = cells // g, cells % g
    for k in range(n):
        x[k, 0, i[k], j[k]] = 0.05
        x[k, 1:4, i[k], j[k]] = torch.tensor([0.8, 0.2, 0.1])
        x[k, 4, i[k], j[k]] = 1.0
    q = euler_to_quaternion(torch.tensor([[math.pi, 0.0, 0.0]])).expand(n, 4)
    action = torch.cat([block, torch.full((n, 1), 0.03), q, torch.ones(n, 2)], dim=1)
    return x, action


def test_it_learns_to_go_to_the_block():
    grid = TopDownGrid(cells=32)
    torch.manual_seed(3)

    def scenes(n):
        return block_scenes(n, grid)

    policy = HeatmapPolicy(cond_dim=1, grid=grid, width=16)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    x, action = scenes(64)
    target = encode_action(action, grid)
    state = torch.zeros(64, 1)
    for _ in range(60):
        loss = heatmap_loss(policy(x, state, target["cell"]), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    test_x, test_action = scenes(32)
    with torch.no_grad():
        got = policy.act(test_x, torch.zeros(32, 1))
    error = (got[:, :2] - test_action[:, :2]).norm(dim=1)
    dx, _ = grid.cell_size()
    assert (error < 1.5 * dx).float().mean() > 0.9, error


def test_the_instruction_picks_which_object_the_heatmap_lights_up():
    # Two blocks, red and blue, anywhere; the instruction names one. A policy that ignored
    # the instruction could not beat 50 %.
    from drema.features import conditioning, conditioning_dim, instruction_features

    a, b = instruction_features(["go to the red block", "go to the blue block"])
    assert not torch.allclose(a, b)
    assert torch.equal(instruction_features(["Go to the RED block"])[0], a)
    g = 16
    grid = TopDownGrid(cells=g)
    torch.manual_seed(4)

    def scenes(n):
        x = torch.zeros(n, 5, g, g)
        cells = torch.stack([torch.randperm(g * g)[:2] for _ in range(n)])
        red = torch.rand(n) < 0.5
        for k in range(n):
            for c, colour in zip(cells[k], ([0.9, 0.1, 0.1], [0.1, 0.1, 0.9])):
                i, j = c // g, c % g
                x[k, 0, i, j] = 0.05
                x[k, 1:4, i, j] = torch.tensor(colour)
                x[k, 4, i, j] = 1.0
        target = torch.where(red, cells[:, 0], cells[:, 1])
        texts = ["go to the red block" if r else "go to the blue block" for r in red]
        cond = conditioning(torch.zeros(n, 1), torch.zeros(n, dtype=torch.long), texts)
        return x, cond, target

    policy = HeatmapPolicy(cond_dim=conditioning_dim(1), grid=grid, width=16)
    # 6e-3: at 3e-3 one seed in four stays at 50 % for 200 steps; at 6e-3 four of four
    # reach ≥ 98 %.
    opt = torch.optim.Adam(policy.parameters(), lr=6e-3)
    x, cond, target = scenes(256)
    for _ in range(200):
        rows = torch.randint(0, 256, (32,))
        loss = torch.nn.functional.cross_entropy(policy(x[rows], cond[rows])["cell"], target[rows])
        opt.zero_grad()
        loss.backward()
        opt.step()
    tx, tcond, ttarget = scenes(128)
    with torch.no_grad():
        got = policy(tx, tcond)["cell"].argmax(1)
    assert (got == ttarget).float().mean() > 0.85, (got == ttarget).float().mean()


def test_a_feature_cache_selects_and_joins_episodes():
    from drema.features import FeatureCache

    def cache(n, files):
        return FeatureCache(
            {
                "grid": torch.rand(n, 5, 4, 4).half(),
                "state": torch.rand(n, 3),
                "keyframe": torch.arange(n),
                "action": torch.rand(n, 9),
                "episode": torch.arange(n) % len(files),
                "instructions": [f"t{i}" for i in range(n)],
            },
            files,
        )

    a, b = cache(4, ["a0", "a1"]), cache(3, ["b0"])
    joined = FeatureCache.concat([a, b])
    assert len(joined) == 7 and joined.files == ["a0", "a1", "b0"]
    assert joined.tensors["episode"].tolist() == [0, 1, 0, 1, 2, 2, 2]
    only = joined.episodes_of({"a1", "b0"})
    assert only.tensors["instructions"] == ["t1", "t3", "t0", "t1", "t2"]
    assert only.conditioning(torch.arange(5)).shape == (5, 3 + 16 + 32)


def test_without_joint_state_the_policy_reads_only_the_gripper_flag(tmp_path):
    from drema.eval import CheckpointPolicy
    from drema.features import conditioning_dim
    from drema.train import make_policy, save

    grid = TopDownGrid(cells=16)
    torch.manual_seed(0)
    model = make_policy("heatmap", 1, 10, grid, joint_state=False).eval()
    x = torch.rand(2, 5, 16, 16)
    cond = torch.rand(2, conditioning_dim(10))
    moved = cond.clone()
    moved[:, :9] = torch.rand(2, 9)  # other joint positions, the same gripper flag
    with torch.no_grad():
        assert torch.equal(model(x, cond)["cell"], model(x, moved)["cell"])
        flag = cond.clone()
        flag[:, 9] = 1 - flag[:, 9]
        assert not torch.equal(model(x, cond)["rotation"], model(x, flag)["rotation"])
    # The checkpoint keeps it.
    save(model, "heatmap", ["front"], [f"j{i}" for i in range(9)], [64, 64], tmp_path / "p.pt")
    loaded = CheckpointPolicy(tmp_path / "p.pt").model
    assert loaded.unread_state == 9
    with torch.no_grad():
        assert torch.equal(loaded(x, moved)["cell"], model(x, cond)["cell"])


def test_the_trainer_learns_in_bfloat16_with_a_cosine_schedule():
    """drema.train.fit's cheaper settings (bfloat16 autocast, cosine decay) still learn the
    go-to-the-block task from a feature cache, and a typo in either is refused."""
    import pytest
    from drema.features import FeatureCache
    from drema.train import fit, make_policy

    grid = TopDownGrid(cells=32)
    torch.manual_seed(5)

    def cache(n):
        x, action = block_scenes(n, grid)
        tensors = {
            "grid": x.half(),
            "state": torch.ones(n, 2),
            "keyframe": torch.zeros(n, dtype=torch.long),
            "action": action,
            "episode": torch.arange(n),
            "instructions": ["go to the block"] * n,
        }
        return FeatureCache(tensors, [f"e{k}" for k in range(n)])

    train, test = cache(64), cache(32)
    policy = make_policy("heatmap", 1, 2, grid)
    losses = fit(policy, train, 120, 16, 3e-3, precision="bfloat16", schedule="cosine")
    assert all(math.isfinite(v) for v in losses) and losses[-1] < 0.5 * losses[0], losses[::20]
    with torch.no_grad():
        got = policy.act(test.tensors["grid"].float(), test.conditioning(torch.arange(32)))
    error = (got[:, :2] - test.tensors["action"][:, :2]).norm(dim=1)
    dx, _ = grid.cell_size()
    assert (error < 1.5 * dx).float().mean() > 0.9, error
    for bad in ({"precision": "fp8"}, {"schedule": "linear"}):
        with pytest.raises(ValueError, match="unknown"):
            fit(policy, train, 1, **bad)


def test_the_previous_keyframe_is_found_moved_with_the_scene_and_read(tmp_path):
    """The policy that reads its previous keyframe: the cache finds each sample's previous
    keyframe in its episode, augmentation moves it with the target as one rigid motion (none
    stays none), the output depends on it, and a checkpoint and the live-loop policy keep it."""
    from drema.eval import CheckpointPolicy
    from drema.features import FeatureCache, conditioning_dim
    from drema.heatmap import previous_features
    from drema.train import make_policy, save

    # Two episodes, keyframes out of order, episode 1's keyframe 1 missing.
    episode = torch.tensor([0, 0, 0, 1, 1])
    keyframe = torch.tensor([2, 0, 1, 0, 2])
    action = torch.rand(5, 9) + 0.1
    cache = FeatureCache(
        {
            "grid": torch.zeros(5, 5, 4, 4).half(),
            "state": torch.zeros(5, 2),
            "keyframe": keyframe,
            "action": action,
            "episode": episode,
            "instructions": ["x"] * 5,
        },
        ["e0", "e1"],
    )
    previous = cache.previous_actions(torch.arange(5))
    assert torch.equal(previous[0], action[2]) and torch.equal(previous[2], action[1])
    assert not previous[[1, 3, 4]].any()  # keyframe 0, and a missing keyframe 1

    grid = TopDownGrid(x0=0.0, x1=0.8, y0=-0.4, y1=0.4, cells=32)
    q = euler_to_quaternion(torch.tensor([[math.pi, 0.0, 0.3], [math.pi, 0.0, -1.0]]))
    target = torch.cat([torch.tensor([[0.3, 0.1, 0.05]]), q[:1], torch.tensor([[1.0, 0.0]])], 1)
    before = torch.cat([torch.tensor([[0.5, -0.2, 0.15]]), q[1:], torch.tensor([[0.0, 1.0]])], 1)
    poses = torch.stack([torch.cat([target, before]), torch.cat([target, torch.zeros(1, 9)])])
    poses = poses.repeat(32, 1, 1)  # [64, 2, 9]: each sample's target and previous keyframe
    x = torch.zeros(64, 5, 32, 32)
    _, moved = augment(x, poses, grid, Augmentation(180, 0.1), torch.Generator().manual_seed(3))
    assert not moved[1::2, 1].any()  # no previous keyframe stays none
    # One rigid motion per sample: the distance and the yaw difference between the two poses
    # are kept.
    distance = (moved[0::2, 0, :2] - moved[0::2, 1, :2]).norm(dim=1)
    assert torch.allclose(distance, (target[0, :2] - before[0, :2]).norm().expand(32), atol=1e-5)
    yaw = quaternion_to_euler(moved[0::2].reshape(-1, 9)[:, 3:7])[:, 2].view(32, 2)
    assert torch.allclose(torch.cos(yaw[:, 0] - yaw[:, 1]), torch.cos(torch.tensor(1.3)).expand(32))
    f = previous_features(torch.cat([before, torch.zeros(1, 9)]), grid)
    assert torch.allclose(
        f[0], torch.tensor([0.1, -0.2, 0.15, math.cos(-1.0), math.sin(-1.0), 1.0])
    )
    assert not f[1].any()

    torch.manual_seed(0)
    model = make_policy("heatmap", 1, 2, grid, previous_keyframe=True).eval()
    grid_input, cond = torch.rand(2, 5, 32, 32), torch.rand(2, conditioning_dim(2))
    for layer in (model.film3, model.film2):  # make the conditioning matter from the start
        torch.nn.init.normal_(layer.weight)
    with torch.no_grad():
        a = model(grid_input, cond, previous=before.expand(2, 9))["cell"]
        b = model(grid_input, cond, previous=torch.zeros(2, 9))["cell"]
    assert not torch.allclose(a, b)
    save(model, "heatmap", ["front"], ["j0"], [64, 64], tmp_path / "p.pt")
    loaded = CheckpointPolicy(tmp_path / "p.pt")
    assert loaded.model.previous_keyframe and not loaded.previous.any()
    with torch.no_grad():
        assert torch.equal(loaded.model(grid_input, cond, previous=before.expand(2, 9))["cell"], a)
