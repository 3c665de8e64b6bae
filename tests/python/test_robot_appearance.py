"""drema's robot appearance of a URDF it did not write, against another renderer: the visual
surface drema samples from pybullet_data's Franka Panda (OBJ meshes with MTL materials and a
PNG texture behind package:// URIs), posed by PyBullet's own link frames and projected into a
PyBullet camera, covers exactly the silhouette PyBullet draws of that robot."""

from __future__ import annotations

from pathlib import Path

import drema
import numpy as np
import pybullet as pb
import pybullet_data

ROOT = Path(pybullet_data.getDataPath()) / "franka_panda"
URDF = ROOT / "panda.urdf"
W, H = 320, 240


def quaternion_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pybullet_view(q):
    """PyBullet's segmentation mask of the Panda at joint positions ``q`` (arm), its link
    frames (URDF link frame = PyBullet's worldLinkFrame) and its camera matrices."""
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=client)
        joints = [
            pb.getJointInfo(robot, i, physicsClientId=client)
            for i in range(pb.getNumJoints(robot, physicsClientId=client))
        ]
        arm = [j[0] for j in joints if j[2] == pb.JOINT_REVOLUTE]
        for i, qi in zip(arm, q):
            pb.resetJointState(robot, i, qi, physicsClientId=client)
        for j in joints:
            if j[2] == pb.JOINT_PRISMATIC:
                pb.resetJointState(robot, j[0], 0.03, physicsClientId=client)
        # PyBullet's base frame is the base link's inertial frame: undo its local offset.
        com_pos, com_orn = pb.getBasePositionAndOrientation(robot, physicsClientId=client)
        local_pos, local_orn = pb.getDynamicsInfo(robot, -1, physicsClientId=client)[3:5]
        inv_pos, inv_orn = pb.invertTransform(local_pos, local_orn)
        base_pos, base_orn = pb.multiplyTransforms(com_pos, com_orn, inv_pos, inv_orn)
        frames = {"panda_link0": (np.array(base_pos), quaternion_matrix(base_orn))}
        for j in joints:
            s = pb.getLinkState(robot, j[0], computeForwardKinematics=1, physicsClientId=client)
            frames[j[12].decode()] = (np.array(s[4]), quaternion_matrix(s[5]))
        view = pb.computeViewMatrix([1.3, 0.9, 0.9], [0.1, 0.0, 0.45], [0, 0, 1])
        proj = pb.computeProjectionMatrixFOV(50, W / H, 0.05, 5.0)
        _, _, _, _, seg = pb.getCameraImage(
            W, H, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=client
        )
        mask = np.reshape(np.array(seg), (H, W)) == robot
        return mask, frames, np.array(view).reshape(4, 4).T, np.array(proj).reshape(4, 4).T
    finally:
        pb.disconnect(client)


def test_drema_draws_the_silhouette_pybullet_draws():
    links, index, points, colors = drema.robot_surface(URDF, spacing=0.002, package_path=[ROOT])
    # Every link with visual meshes has samples; the texture gives more than one colour.
    counts = np.bincount(index, minlength=len(links))
    for name in ["panda_link0", "panda_link3", "panda_link7", "panda_hand", "panda_leftfinger"]:
        assert counts[links.index(name)] > 500, (name, counts[links.index(name)])
    assert len(np.unique(np.round(colors, 2), axis=0)) > 5
    for q in ([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8], [0.6, 0.3, -0.4, -1.6, 0.5, 2.4, -0.3]):
        mask, frames, view, proj = pybullet_view(q)
        hit = hits((links, index, points, colors), frames, view, proj)
        # One pixel of slack either way: the two rasterisations round edges differently.
        grown = mask.copy()
        grown[1:] |= mask[:-1]
        grown[:-1] |= mask[1:]
        grown[:, 1:] |= mask[:, :-1]
        grown[:, :-1] |= mask[:, 1:]
        shrunk = mask.copy()
        shrunk[1:] &= mask[:-1]
        shrunk[:-1] &= mask[1:]
        shrunk[:, 1:] &= mask[:, :-1]
        shrunk[:, :-1] &= mask[:, 1:]
        assert mask.sum() > 2000, mask.sum()
        precision = (hit & grown).sum() / hit.sum()
        recall = (hit & shrunk).sum() / shrunk.sum()
        assert precision > 0.99, (q, precision)
        assert recall > 0.98, (q, recall)


def hits(surface, frames, view, proj) -> np.ndarray:
    """The pixels of a PyBullet camera that ``drema.robot_surface``'s samples land on, posed
    by PyBullet's link frames."""
    links, index, points, _ = surface
    world = np.empty_like(points)
    for k, name in enumerate(links):
        sel = index == k
        if sel.any():
            p, r = frames[name]
            world[sel] = points[sel] @ r.T + p
    clip = np.c_[world, np.ones(len(world))] @ (proj @ view).T
    ndc = clip[:, :3] / clip[:, 3:4]
    u = np.floor((ndc[:, 0] + 1) / 2 * W).astype(int)
    v = np.floor((1 - ndc[:, 1]) / 2 * H).astype(int)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    hit = np.zeros((H, W), bool)
    hit[v[inside], u[inside]] = True
    return hit


def test_the_bundled_panda_draws_the_real_pandas_silhouette():
    """A user who passes no URDF gets the real Panda's shape: the bundled Panda's visual
    surface (its built-in meshes, decimated), posed by PyBullet's link frames of pybullet_data's
    Panda, covers PyBullet's silhouette of that robot as well as pybullet_data's own meshes do
    (the IoU of both is bounded by the two rasterisations' edge rules, about 0.93)."""
    bundled = Path(__file__).resolve().parents[2] / "crates/drema-sim/assets/panda.urdf"
    ours = drema.robot_surface(str(bundled), spacing=0.002)
    real = drema.robot_surface(str(URDF), spacing=0.002, package_path=[ROOT])
    for q in ([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8], [0.6, 0.3, -0.4, -1.6, 0.5, 2.4, -0.3]):
        mask, frames, view, proj = pybullet_view(q)
        iou = {}
        for name, surface in (("bundled", ours), ("pybullet_data", real)):
            hit = hits(surface, frames, view, proj)
            iou[name] = (hit & mask).sum() / (hit | mask).sum()
        assert iou["bundled"] > 0.9 and iou["bundled"] > iou["pybullet_data"] - 0.01, (q, iou)
