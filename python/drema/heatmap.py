"""A keyframe policy that can use equivariant data: the next TCP translation as a heatmap over
a top-down grid of the table, the rotation as discrete Euler-angle bins, the gripper and
collision flags as logits.

What it follows: the top-down orthographic heightmap input and per-pixel translation output
of Transporter Networks (Zeng et al., CoRL 2020) — a fully convolutional network, so a
translated scene gives a translated heatmap — with PerAct's discretisation of the rest of the
action (Shridhar et al., CoRL 2022: 5° bins per Euler angle, gripper and collision logits; a
height bin here, where PerAct has a voxel grid). Every camera's back-projected points are
fused into the grid (per cell: the highest point's height and colour, and occupancy), so the
policy sees the scene in the world frame whatever the cameras.

Shapes: a grid of ``G × G`` cells over ``bounds`` (x and y in metres, world frame); inputs
``rgb`` [B, C, 3, H, W] in 0–1 and ``points`` [B, C, 3, H, W] metres as
:class:`drema.torch.KeyframeDataset` gives them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

ROTATION_BINS = 72  # 5° per bin, as PerAct


@dataclass(frozen=True)
class TopDownGrid:
    """The workspace seen from above: ``cells × cells`` over x ∈ [x0, x1], y ∈ [y0, y1] metres
    (world frame), heights z ∈ [z0, z1] in ``height_bins`` bins."""

    x0: float = 0.0
    x1: float = 0.9
    y0: float = -0.45
    y1: float = 0.45
    z0: float = 0.0
    z1: float = 0.45
    cells: int = 64
    height_bins: int = 32

    def cell_size(self) -> tuple[float, float]:
        return (self.x1 - self.x0) / self.cells, (self.y1 - self.y0) / self.cells

    def cell_of(self, xy: torch.Tensor) -> torch.Tensor:
        """[..., 2] metres → flat cell index [...] (row = x, column = y), clamped to the grid."""
        dx, dy = self.cell_size()
        i = ((xy[..., 0] - self.x0) / dx).floor().long().clamp(0, self.cells - 1)
        j = ((xy[..., 1] - self.y0) / dy).floor().long().clamp(0, self.cells - 1)
        return i * self.cells + j

    def centre_of(self, cell: torch.Tensor) -> torch.Tensor:
        """Flat cell index [...] → its centre [..., 2] metres."""
        dx, dy = self.cell_size()
        i, j = cell // self.cells, cell % self.cells
        return torch.stack([self.x0 + (i + 0.5) * dx, self.y0 + (j + 0.5) * dy], dim=-1)

    def height_bin(self, z: torch.Tensor) -> torch.Tensor:
        dz = (self.z1 - self.z0) / self.height_bins
        return ((z - self.z0) / dz).floor().long().clamp(0, self.height_bins - 1)

    def height_of(self, b: torch.Tensor) -> torch.Tensor:
        dz = (self.z1 - self.z0) / self.height_bins
        return self.z0 + (b.float() + 0.5) * dz


def top_down(rgb: torch.Tensor, points: torch.Tensor, grid: TopDownGrid) -> torch.Tensor:
    """Fuses every camera's points into the grid: [B, 5, G, G] = height of the highest point
    above z0 (metres, 0 where empty), its RGB, and occupancy (0/1)."""
    b = rgb.shape[0]
    g = grid.cells
    pts = points.permute(0, 1, 3, 4, 2).reshape(b, -1, 3)
    col = rgb.permute(0, 1, 3, 4, 2).reshape(b, -1, 3)
    valid = (pts.abs().sum(-1) > 0) & (pts[..., 2] >= grid.z0) & (pts[..., 2] <= grid.z1)
    dx, dy = grid.cell_size()
    i = ((pts[..., 0] - grid.x0) / dx).floor().long()
    j = ((pts[..., 1] - grid.y0) / dy).floor().long()
    valid &= (i >= 0) & (i < g) & (j >= 0) & (j < g)
    cell = torch.where(valid, i * g + j, torch.zeros_like(i))
    height = torch.where(valid, pts[..., 2] - grid.z0, torch.full_like(pts[..., 2], -1.0))
    top = torch.full((b, g * g), -1.0).scatter_reduce(1, cell, height, reduce="amax")
    # The colour of the highest point of each cell: the points that reach the cell's top.
    at_top = valid & (height >= top.gather(1, cell) - 1e-6)
    weight = at_top.float()
    count = torch.zeros(b, g * g).scatter_add(1, cell, weight)
    colour = torch.zeros(b, g * g, 3).scatter_add(
        1, cell.unsqueeze(-1).expand(-1, -1, 3), col * weight.unsqueeze(-1)
    ) / count.clamp(min=1).unsqueeze(-1)
    occupied = (top >= 0).float()
    out = torch.cat(
        [(top.clamp(min=0) * occupied).unsqueeze(-1), colour, occupied.unsqueeze(-1)], dim=-1
    )
    return out.view(b, g, g, 5).permute(0, 3, 1, 2).contiguous()


def quaternion_to_euler(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions [..., 4] (x, y, z, w) → fixed-axis roll, pitch, yaw [..., 3] radians
    (R = Rz(yaw)·Ry(pitch)·Rx(roll), as URDF rpy)."""
    x, y, z, w = q.unbind(-1)
    roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = torch.asin((2 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return torch.stack([roll, pitch, yaw], dim=-1)


def euler_to_quaternion(e: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`quaternion_to_euler`; w ≥ 0."""
    r, p, y = (e[..., k] / 2 for k in range(3))
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    q = torch.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        dim=-1,
    )
    return torch.where(q[..., 3:4] < 0, -q, q)


def rotation_bins(euler: torch.Tensor) -> torch.Tensor:
    """Euler angles [..., 3] radians → bins [..., 3] in 0…71, as PerAct codes them: the nearest
    multiple of 5° (−180° + 5°·bin), so 0°, ±90° and 180° (= −180°, bin 0) are exact."""
    step = 2 * math.pi / ROTATION_BINS
    return torch.remainder(torch.round((euler + math.pi) / step).long(), ROTATION_BINS)


def bin_angles(rotation: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`rotation_bins`: bins [..., 3] → the multiples of 5° they stand for
    [..., 3], radians in [−π, π)."""
    return rotation.float() * (2 * math.pi / ROTATION_BINS) - math.pi


@dataclass(frozen=True)
class Augmentation:
    """PerAct's training-time augmentation, in the top-down grid: each sample's scene and
    keyframe turned by a yaw drawn uniformly in ±``yaw_deg`` degrees about the grid's centre,
    then shifted by up to ±``shift`` metres in x and y (world frame). A sample whose target
    would leave the grid keeps its own pose. ``Augmentation()`` (0°, 0 m) is none."""

    yaw_deg: float = 0.0
    shift: float = 0.0

    def __bool__(self) -> bool:
        return self.yaw_deg > 0 or self.shift > 0


def augment(
    grid_input: torch.Tensor,
    action: torch.Tensor,
    grid: TopDownGrid,
    augmentation: Augmentation,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One random planar roto-translation per sample (:class:`Augmentation`) applied alike to
    the top-down grid [B, 5, G, G] (nearest-cell resampling, empty outside) and to the keyframe
    actions [B, 9] — or [B, K, 9], several poses of each sample moved alike, the first being
    the target — (position turned and shifted, orientation turned about the world z axis;
    height and flags unchanged; an all-zero action, "none", stays zero). A sample whose target
    would leave the grid keeps its pose. Returns both, transformed."""
    poses = action if action.dim() == 3 else action[:, None]
    b, g = grid_input.shape[0], grid.cells
    theta = (torch.rand(b, generator=generator) * 2 - 1) * math.radians(augmentation.yaw_deg)
    shift = (torch.rand(b, 2, generator=generator) * 2 - 1) * augmentation.shift
    centre = torch.tensor([(grid.x0 + grid.x1) / 2, (grid.y0 + grid.y1) / 2])
    dx, dy = grid.cell_size()

    def turn(v: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
        c, s = angle.cos(), angle.sin()
        return torch.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)

    target = turn(poses[:, 0, :2] - centre, theta) + centre + shift
    inside = (
        (target[:, 0] > grid.x0 + dx)
        & (target[:, 0] < grid.x1 - dx)
        & (target[:, 1] > grid.y0 + dy)
        & (target[:, 1] < grid.y1 - dy)
    )
    theta = torch.where(inside, theta, torch.zeros_like(theta))
    shift = torch.where(inside[:, None], shift, torch.zeros_like(shift))
    xy = turn(poses[..., :2] - centre, theta[:, None]) + centre + shift[:, None]
    xy = torch.where(inside[:, None, None], xy, poses[..., :2])
    # Each output cell's centre, carried back into the input grid.
    cells = grid.centre_of(torch.arange(g * g)).view(g, g, 2)
    source = turn(cells[None] - centre - shift[:, None, None], -theta[:, None, None]) + centre
    # grid_sample's (x, y) are (column, row) = (world y, world x), normalised to −1…1.
    normalised = torch.stack(
        [
            (source[..., 1] - grid.y0) / (grid.y1 - grid.y0) * 2 - 1,
            (source[..., 0] - grid.x0) / (grid.x1 - grid.x0) * 2 - 1,
        ],
        -1,
    )
    out = nn.functional.grid_sample(
        grid_input, normalised, mode="nearest", padding_mode="zeros", align_corners=False
    )
    half = theta[:, None].expand(-1, poses.shape[1]) / 2
    zero = torch.zeros_like(half)
    q = _quaternion_product(torch.stack([zero, zero, half.sin(), half.cos()], -1), poses[..., 3:7])
    moved = torch.cat([xy, poses[..., 2:3], q, poses[..., 7:]], dim=-1)
    moved = torch.where((poses == 0).all(dim=-1, keepdim=True), 0.0, moved)
    return out, moved if action.dim() == 3 else moved[:, 0]


def _quaternion_product(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a ⊗ b of quaternions [..., 4] (x, y, z, w)."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def encode_action(action: torch.Tensor, grid: TopDownGrid) -> dict[str, torch.Tensor]:
    """Keyframe actions [B, 9] (position, quaternion x y z w, gripper_open, ignore_collisions)
    → class targets: ``cell`` [B], ``height`` [B], ``rotation`` [B, 3] bins, ``flags`` [B, 2]."""
    return {
        "cell": grid.cell_of(action[:, :2]),
        "height": grid.height_bin(action[:, 2]),
        "rotation": rotation_bins(quaternion_to_euler(action[:, 3:7])),
        "flags": action[:, 7:9],
    }


def decode_action(
    cell: torch.Tensor,
    height: torch.Tensor,
    rotation: torch.Tensor,
    flags: torch.Tensor,
    grid: TopDownGrid,
) -> torch.Tensor:
    """Bins back to keyframe actions [B, 9]: cell and height-bin centres, the rotation bins'
    exact angles (:func:`bin_angles`); flags thresholded at 0.5."""
    xy = grid.centre_of(cell)
    z = grid.height_of(height)
    q = euler_to_quaternion(bin_angles(rotation))
    return torch.cat([xy, z.unsqueeze(-1), q, (flags > 0.5).float()], dim=-1)


PREVIOUS_DIM = 6


def previous_features(previous: torch.Tensor, grid: TopDownGrid) -> torch.Tensor:
    """Previous keyframe actions [B, 9] (TCP position m, quaternion x, y, z, w, flags; world
    frame; all zeros: none, as before the first keyframe) → [B, 6]: the position relative to
    the grid's centre (m), the cosine and sine of the yaw, and 1 where there is one (all zero
    where there is none)."""
    present = (previous != 0).any(dim=1, keepdim=True).float()
    centre = torch.tensor([(grid.x0 + grid.x1) / 2, (grid.y0 + grid.y1) / 2, 0.0])
    yaw = quaternion_to_euler(
        torch.where(present > 0, previous[:, 3:7], torch.tensor([0.0, 0.0, 0.0, 1.0]))
    )[:, 2:3]
    features = torch.cat([previous[:, :3] - centre, yaw.cos(), yaw.sin(), present], dim=1)
    return features * present


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1),
        nn.ReLU(),
        nn.Conv2d(cout, cout, 3, padding=1),
        nn.ReLU(),
    )


class HeatmapPolicy(nn.Module):
    """Top-down grid [B, 5, G, G] + conditioning [B, D] (:func:`drema.features.conditioning`:
    state, keyframe index, instruction; the first ``unread_state`` entries — the joint
    positions — zeroed when it is to read only the gripper flag of the state, as PerAct does)
    and, with ``previous_keyframe``, the previous keyframe action [B, 9] (world frame; zeros
    for none: :func:`previous_features`) → translation heatmap logits [B, G·G], height
    [B, height_bins], rotation [B, 3, 72] and flag [B, 2] logits.

    A small U-Net: the heatmap is translation-equivariant; the conditioning modulates the
    bottleneck and the first decoder stage (FiLM: per-channel scale and shift), so the
    instruction picks which object the heatmap lights up; the other heads read the decoder's
    features at the chosen cell (as Transporter Networks read a crop there), the pooled
    bottleneck and the conditioning."""

    def __init__(
        self,
        cond_dim: int,
        grid: TopDownGrid = TopDownGrid(),
        width: int = 16,
        unread_state: int = 0,
        previous_keyframe: bool = False,
    ) -> None:
        super().__init__()
        self.grid = grid
        # The leading conditioning entries the policy does not read (zeroed): the joint
        # positions, where it reads only the gripper flag, keyframe index and instruction.
        self.unread_state = unread_state
        # Whether it reads the previous keyframe (where the gripper went last and its yaw: what
        # a top-down scene does not show, e.g. the yaw a grasped cube must keep).
        self.previous_keyframe = previous_keyframe
        if previous_keyframe:
            cond_dim += PREVIOUS_DIM
        w = width
        self.down1 = _block(5, w)
        self.down2 = _block(w, 2 * w)
        self.down3 = _block(2 * w, 4 * w)
        self.pool = nn.MaxPool2d(2)
        self.film3 = nn.Linear(cond_dim, 2 * 4 * w)
        self.film2 = nn.Linear(cond_dim, 2 * 2 * w)
        for film in (self.film3, self.film2):  # start as the identity modulation
            nn.init.zeros_(film.weight)
            nn.init.zeros_(film.bias)
        self.up2 = _block(4 * w + 2 * w, 2 * w)
        self.up1 = _block(2 * w + w, w)
        self.heatmap = nn.Conv2d(w, 1, 1)
        self.head = nn.Sequential(
            nn.Linear(4 * w + w + cond_dim, 256),
            nn.ReLU(),
            nn.Linear(256, grid.height_bins + 3 * ROTATION_BINS + 2),
        )

    @staticmethod
    def _film(x: torch.Tensor, film: nn.Linear, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = film(cond).chunk(2, dim=1)
        return x * (1 + scale[:, :, None, None]) + shift[:, :, None, None]

    def forward(
        self,
        grid_input: torch.Tensor,
        cond: torch.Tensor,
        cell: torch.Tensor | None = None,
        previous: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """The logits; the height, rotation and flag heads read the decoder's features at
        ``cell`` [B] (flat cell indices: the target's in training) or, when None, at the
        heatmap's most likely cell. ``previous`` [B, 9]: the previous keyframe actions (needed
        with ``previous_keyframe``)."""
        if self.unread_state:
            k = self.unread_state
            cond = torch.cat([torch.zeros_like(cond[:, :k]), cond[:, k:]], dim=1)
        if self.previous_keyframe:
            if previous is None:
                raise ValueError("this policy reads the previous keyframe: pass previous=")
            cond = torch.cat([cond, previous_features(previous, self.grid)], dim=1)
        d1 = self.down1(grid_input)
        d2 = self.down2(self.pool(d1))
        d3 = self._film(self.down3(self.pool(d2)), self.film3, cond)
        u2 = self.up2(torch.cat([nn.functional.interpolate(d3, scale_factor=2), d2], dim=1))
        u2 = self._film(u2, self.film2, cond)
        u1 = self.up1(torch.cat([nn.functional.interpolate(u2, scale_factor=2), d1], dim=1))
        heat = self.heatmap(u1).flatten(1)
        if cell is None:
            cell = heat.argmax(1)
        local = u1.flatten(2).gather(2, cell.view(-1, 1, 1).expand(-1, u1.shape[1], 1))[..., 0]
        pooled = d3.amax(dim=(2, 3))
        out = self.head(torch.cat([pooled, local, cond], dim=1))
        h = self.grid.height_bins
        return {
            "cell": heat,
            "height": out[:, :h],
            "rotation": out[:, h : h + 3 * ROTATION_BINS].view(-1, 3, ROTATION_BINS),
            "flags": out[:, h + 3 * ROTATION_BINS :],
        }

    def act(
        self, grid_input: torch.Tensor, cond: torch.Tensor, previous: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The most likely keyframe actions [B, 9] (flags 0/1)."""
        out = self.forward(grid_input, cond, previous=previous)
        return decode_action(
            out["cell"].argmax(1),
            out["height"].argmax(1),
            out["rotation"].argmax(2),
            torch.sigmoid(out["flags"]),
            self.grid,
        )


def heatmap_loss(out: dict[str, torch.Tensor], target: dict[str, torch.Tensor]) -> torch.Tensor:
    """``out`` from ``policy(x, cond, target["cell"])``. Cross-entropy of the heatmap, height
    and each rotation angle; BCE of the flags."""
    ce = nn.functional.cross_entropy
    rotation = sum(ce(out["rotation"][:, k], target["rotation"][:, k]) for k in range(3))
    return (
        ce(out["cell"], target["cell"])
        + ce(out["height"], target["height"])
        + rotation / 3
        + nn.functional.binary_cross_entropy_with_logits(out["flags"], target["flags"])
    )


def batch_inputs(batch: dict, grid: TopDownGrid) -> tuple[torch.Tensor, torch.Tensor]:
    """A :class:`drema.torch.KeyframeDataset` batch → (top-down grid, conditioning)."""
    from drema.features import conditioning

    cond = conditioning(batch["observation.state"], batch["frame_index"], batch["task"])
    return top_down(batch["rgb"], batch["points"], grid), cond


__all__ = [
    "ROTATION_BINS",
    "TopDownGrid",
    "top_down",
    "quaternion_to_euler",
    "euler_to_quaternion",
    "rotation_bins",
    "bin_angles",
    "Augmentation",
    "augment",
    "PREVIOUS_DIM",
    "previous_features",
    "encode_action",
    "decode_action",
    "HeatmapPolicy",
    "heatmap_loss",
    "batch_inputs",
]
