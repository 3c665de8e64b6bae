"""drema's CPU renderer against gsplat's pure-PyTorch reference (`gsplat.cuda._torch_impl`):
projection, covariances and SH colours from gsplat, composited per pixel by a plain
brute-force loop here (gsplat's rasterizer itself needs CUDA), on seeded random scenes."""

from __future__ import annotations

import json
import math

import gsplat.cuda._torch_impl as torch_impl
import numpy as np
import pytest
import torch
from conftest import cargo
from plyfile import PlyData, PlyElement

W, H = 48, 36
FX, FY, CX, CY = 60.0, 62.0, 25.0, 17.0  # gsplat's pixel centres are at x + 0.5


def random_scene(seed: int, n: int, degree: int):
    rng = np.random.default_rng(seed)
    means = np.stack(
        [rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(1.0, 2.5, n)], 1
    )
    quats = rng.normal(size=(n, 4))  # w, x, y, z
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    log_scales = rng.uniform(-3.5, -2.2, (n, 3))
    opacities = rng.uniform(0.2, 0.9, n)  # below gsplat's 0.999 and 3DGS's 0.99 caps
    k = (degree + 1) ** 2
    sh = rng.normal(size=(n, k, 3)) * np.array([1.0] + [0.3] * (k - 1))[None, :, None]
    return means, quats, log_scales, opacities, sh


def write_ply(path, means, quats, log_scales, opacities, sh):
    n, k, _ = sh.shape
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    data = np.zeros(n, dtype=[(name, "f4") for name in names])
    data["x"], data["y"], data["z"] = means.T
    for c in range(3):
        data[f"f_dc_{c}"] = sh[:, 0, c]
    rest = sh[:, 1:, :].transpose(0, 2, 1).reshape(n, -1)  # channel-major
    for i in range(rest.shape[1]):
        data[f"f_rest_{i}"] = rest[:, i]
    data["opacity"] = np.log(opacities / (1 - opacities))
    for i in range(3):
        data[f"scale_{i}"] = log_scales[:, i]
        data[f"rot_{i}"] = quats[:, i]
    data["rot_3"] = quats[:, 3]
    PlyData([PlyElement.describe(data, "vertex")]).write(str(path))


def gsplat_reference(means, quats, log_scales, opacities, sh, degree, viewmat):
    f = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    covars, _ = torch_impl._quat_scale_to_covar_preci(
        f(quats), f(np.exp(log_scales)), compute_preci=False
    )
    K = f([[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    radii, means2d, depths, conics, _ = torch_impl._fully_fused_projection(
        f(means), covars, f(viewmat)[None], K[None], W, H, eps2d=0.3, near_plane=0.01
    )
    cam = np.linalg.inv(viewmat)[:3, 3]
    dirs = f(means - cam)
    colors = torch_impl._spherical_harmonics(degree, dirs, f(sh))
    colors = torch.clamp_min(colors + 0.5, 0.0).numpy()
    radii, means2d, depths, conics = (x[0].numpy() for x in (radii, means2d, depths, conics))
    color = np.zeros((H, W, 3))
    alpha = np.zeros((H, W))
    depth = np.zeros((H, W))
    order = np.argsort(depths, kind="stable")
    for y in range(H):
        for x in range(W):
            px, py = x + 0.5, y + 0.5
            t = 1.0
            c = np.zeros(3)
            d = 0.0
            for i in order:
                if radii[i].max() <= 0:
                    continue
                dx, dy = px - means2d[i, 0], py - means2d[i, 1]
                if abs(dx) > radii[i, 0] or abs(dy) > radii[i, 1]:
                    continue
                a, b, cc = conics[i]
                sigma = 0.5 * (a * dx * dx + cc * dy * dy) + b * dx * dy
                if sigma < 0:
                    continue
                al = min(0.999, opacities[i] * math.exp(-sigma))
                if al < 1 / 255:
                    continue
                nt = t * (1 - al)
                if nt <= 1e-4:
                    break
                c += colors[i] * al * t
                d += depths[i] * al * t
                t = nt
            color[y, x], alpha[y, x] = c, 1 - t
            depth[y, x] = d / (1 - t) if t < 1 else 0.0
    return color, alpha, depth


def camera_json(viewmat) -> dict:
    """The test camera as drema's examples read it (pixel centres at integer coordinates)."""
    return {
        "width": W,
        "height": H,
        "fx": FX,
        "fy": FY,
        "cx": CX - 0.5,
        "cy": CY - 0.5,
        "t_world_camera": np.linalg.inv(viewmat).reshape(-1).tolist(),
    }


def drema_render(tmp_path, ply, viewmat):
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(camera_json(viewmat)))
    run = cargo(
        "run", "-q", "-p", "drema-e2e", "--example", "render_ply", "--", str(ply), str(path)
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    return (
        np.array(out["color"]).reshape(H, W, 3),
        np.array(out["alpha"]).reshape(H, W),
        np.array(out["depth_expected"]).reshape(H, W),
    )


def psnr(a, b):
    return -10 * math.log10(max(np.mean((a - b) ** 2), 1e-20))


@pytest.mark.parametrize("seed,degree", [(0, 0), (1, 1), (2, 3)])
def test_3dgs_matches_gsplat(tmp_path, seed, degree):
    means, quats, log_scales, opacities, sh = random_scene(seed, 120, degree)
    ply = tmp_path / "scene.ply"
    write_ply(ply, means, quats, log_scales, opacities, sh)
    angle = 0.2 * seed
    viewmat = np.eye(4)  # world → camera: a small yaw and offset
    viewmat[:3, :3] = [
        [math.cos(angle), 0, -math.sin(angle)],
        [0, 1, 0],
        [math.sin(angle), 0, math.cos(angle)],
    ]
    viewmat[:3, 3] = [0.05, -0.02, 0.1]
    ref_color, ref_alpha, ref_depth = gsplat_reference(
        means, quats, log_scales, opacities, sh, degree, viewmat
    )
    color, alpha, depth = drema_render(tmp_path, ply, viewmat)
    p = psnr(color, ref_color)
    covered = ref_alpha > 0.5
    # gsplat bounds a Gaussian by 3.33 σ per axis, drema (like 3DGS) by 3 σ of the major axis,
    # so a few edge pixels composite a faint contribution more or less: compare the mean.
    depth_err = np.abs(depth - ref_depth)[covered]
    print(
        f"seed {seed}, degree {degree}: PSNR {p:.1f} dB, alpha PSNR "
        f"{psnr(alpha, ref_alpha):.1f} dB, expected depth error mean "
        f"{depth_err.mean() * 1e3:.3f} mm, max {depth_err.max() * 1e3:.2f} mm"
    )
    assert p >= 40.0
    assert psnr(alpha, ref_alpha) >= 40.0
    assert depth_err.mean() < 1e-3 and depth_err.max() < 0.02


def gsplat_reference_2dgs(means, quats, log_scales, opacities, sh, degree, viewmat):
    import gsplat.cuda._torch_impl_2dgs as impl_2dgs

    f = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    K = f([[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    scales = np.exp(log_scales)
    radii, means2d, depths, M, _ = impl_2dgs._fully_fused_projection_2dgs(
        f(means), f(quats), f(scales), f(viewmat)[None], K[None], W, H, near_plane=0.01
    )
    cam = np.linalg.inv(viewmat)[:3, 3]
    colors = torch_impl._spherical_harmonics(degree, f(means - cam), f(sh))
    colors = torch.clamp_min(colors + 0.5, 0.0).numpy()
    radii, means2d, depths, M = (x[0].numpy() for x in (radii, means2d, depths, M))
    color = np.zeros((H, W, 3))
    alpha = np.zeros((H, W))
    order = np.argsort(depths, kind="stable")
    for y in range(H):
        for x in range(W):
            px, py = x + 0.5, y + 0.5
            t, c = 1.0, np.zeros(3)
            for i in order:
                if radii[i].max() <= 0:
                    continue
                dx, dy = px - means2d[i, 0], py - means2d[i, 1]
                if abs(dx) > radii[i, 0] or abs(dy) > radii[i, 1]:
                    continue
                h_u = -M[i, 0] + M[i, 2] * px
                h_v = -M[i, 1] + M[i, 2] * py
                tmp = np.cross(h_u, h_v)
                s3 = (tmp[0] / tmp[2]) ** 2 + (tmp[1] / tmp[2]) ** 2
                s2 = 2 * (dx * dx + dy * dy)
                al = min(0.999, opacities[i] * math.exp(-0.5 * min(s3, s2)))
                if al < 1 / 255:
                    continue
                nt = t * (1 - al)
                if nt <= 1e-4:
                    break
                c += colors[i] * al * t
                t = nt
            color[y, x], alpha[y, x] = c, 1 - t
    return color, alpha


@pytest.mark.parametrize("seed,degree", [(3, 0), (4, 2)])
def test_2dgs_matches_gsplat(tmp_path, seed, degree):
    means, quats, log_scales, opacities, sh = random_scene(seed, 120, degree)
    ply = tmp_path / "surfels.ply"
    write_ply(ply, means, quats, log_scales, opacities, sh)
    # The 2DGS layout: drop scale_2.
    v = PlyData.read(str(ply))["vertex"].data
    keep = [n for n in v.dtype.names if n != "scale_2"]
    data = np.zeros(len(v), dtype=[(n, "f4") for n in keep])
    for n in keep:
        data[n] = v[n]
    PlyData([PlyElement.describe(data, "vertex")]).write(str(ply))
    viewmat = np.eye(4)
    viewmat[:3, 3] = [0.03, 0.01, 0.0]
    ref_color, ref_alpha = gsplat_reference_2dgs(
        means, quats, log_scales, opacities, sh, degree, viewmat
    )
    color, alpha, _ = drema_render(tmp_path, ply, viewmat)
    p, pa = psnr(color, ref_color), psnr(alpha, ref_alpha)
    print(f"2DGS seed {seed}, degree {degree}: PSNR {p:.1f} dB, alpha PSNR {pa:.1f} dB")
    assert p >= 40.0 and pa >= 40.0


# The backward pass: drema's analytic gradients (the differentiable rasteriser of
# `drema_splat::optimize::raster`, f64) against PyTorch autograd through gsplat's projection,
# covariance and SH code and a vectorised compositor with drema's rules (alpha ≥ 1/255,
# alpha ≤ 0.99, stop before transmittance < 1e-4), on seeded scenes.


def torch_composite(alpha, colors, depths, background):
    """Front-to-back compositing of [P, N] alphas (depth-sorted columns): colour, alpha and
    expected depth per pixel, differentiable."""
    alpha = torch.where(alpha >= 1 / 255, torch.clamp_max(alpha, 0.99), torch.zeros_like(alpha))
    t_after = torch.cumprod(1 - alpha, dim=1)
    keep = torch.cumprod((t_after >= 1e-4).double(), dim=1) > 0
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    t_after = torch.cumprod(1 - alpha, dim=1)
    t_before = torch.cat([torch.ones_like(t_after[:, :1]), t_after[:, :-1]], dim=1)
    w = alpha * t_before
    t_final = t_after[:, -1]
    color = w @ colors + t_final[:, None] * torch.tensor(background, dtype=torch.float64)
    a = 1 - t_final
    d = w @ depths
    depth = torch.where(a > 0, d / torch.where(a > 0, a, torch.ones_like(a)), torch.zeros_like(a))
    return color, a, depth


def autograd_scene(seed: int, n: int, degree: int, kind: str):
    means, quats, log_scales, opacities, sh = random_scene(seed, n, degree)
    if kind == "2dgs":
        log_scales[:, 2] = 0.0
    f = lambda a: torch.tensor(a, dtype=torch.float64, requires_grad=True)  # noqa: E731
    logits = np.log(opacities / (1 - opacities))
    return {
        "means": f(means),
        "quats": f(quats),  # w, x, y, z
        "log_scales": f(log_scales),
        "logits": f(logits),
        "sh": f(sh),
    }


def torch_render(p, degree, viewmat, background, kind, boxes=None):
    K = torch.tensor([[FX, 0, CX], [0, FY, CY], [0, 0, 1]], dtype=torch.float64)
    view = torch.tensor(viewmat, dtype=torch.float64)
    cam = torch.tensor(np.linalg.inv(viewmat)[:3, 3])
    colors = torch_impl._spherical_harmonics(degree, p["means"] - cam, p["sh"])
    colors = torch.clamp_min(colors + 0.5, 0.0)
    opac = torch.sigmoid(p["logits"])
    ys, xs = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    px = xs.reshape(-1, 1).double() + 0.5
    py = ys.reshape(-1, 1).double() + 0.5
    if kind == "3dgs":
        covars, _ = torch_impl._quat_scale_to_covar_preci(
            p["quats"], torch.exp(p["log_scales"]), compute_preci=False
        )
        _, means2d, depths, conics, _ = torch_impl._fully_fused_projection(
            p["means"], covars, view[None], K[None], W, H, eps2d=0.3, near_plane=0.01
        )
        means2d, depths, conics = means2d[0], depths[0], conics[0]
        order = torch.argsort(depths.detach(), stable=True)
        dx = px - means2d[order, 0][None]
        dy = py - means2d[order, 1][None]
        a, b, c = (conics[order, k][None] for k in range(3))
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = opac[order][None] * torch.exp(-sigma)
    else:
        import gsplat.cuda._torch_impl_2dgs as impl_2dgs

        _, means2d, depths, M, _ = impl_2dgs._fully_fused_projection_2dgs(
            p["means"], p["quats"], torch.exp(p["log_scales"]), view[None], K[None], W, H,
            near_plane=0.01,
        )  # fmt: skip
        means2d, depths, M = means2d[0], depths[0], M[0]
        order = torch.argsort(depths.detach(), stable=True)
        Mo = M[order]
        h_u = -Mo[None, :, 0, :] + Mo[None, :, 2, :] * px[..., None]
        h_v = -Mo[None, :, 1, :] + Mo[None, :, 2, :] * py[..., None]
        tmp = torch.cross(h_u, h_v, dim=-1)
        s3 = (tmp[..., 0] / tmp[..., 2]) ** 2 + (tmp[..., 1] / tmp[..., 2]) ** 2
        # The low-pass filter's centre: drema's is the projected centre, gsplat's (like the
        # 2DGS code) the centre of the footprint's bounding box, up to 0.1 px away for a
        # tilted surfel; drema's is computed here.
        pc = p["means"] @ view[:3, :3].T + view[:3, 3]
        centre = torch.stack([FX * pc[:, 0] / pc[:, 2] + CX, FY * pc[:, 1] / pc[:, 2] + CY], 1)
        dx = px - centre[order, 0][None]
        dy = py - centre[order, 1][None]
        s2 = 2 * (dx * dx + dy * dy)
        alpha = opac[order][None] * torch.exp(-0.5 * torch.minimum(s3, s2))
        if boxes is not None:
            # drema draws a surfel only inside its footprint box (at grazing angles the plane
            # meets rays far outside its 3σ disc); in drema's pixels (x, y) = gsplat's − 0.5.
            b = torch.tensor([bx if bx is not None else [0, 0, -1, -1] for bx in boxes])[order]
            x, y = px - 0.5, py - 0.5
            inside = (x >= b[None, :, 0]) & (x <= b[None, :, 2])
            inside &= (y >= b[None, :, 1]) & (y <= b[None, :, 3])
            alpha = torch.where(inside, alpha, torch.zeros_like(alpha))
    return torch_composite(alpha, colors[order], depths[order], background)


@pytest.mark.parametrize("seed,degree,kind", [(5, 3, "3dgs"), (6, 1, "3dgs"), (7, 3, "2dgs")])
def test_gradients_match_autograd_through_gsplat(tmp_path, seed, degree, kind):
    n = 60
    p = autograd_scene(seed, n, degree, kind)
    angle = 0.15
    viewmat = np.eye(4)
    viewmat[:3, :3] = [
        [math.cos(angle), 0, -math.sin(angle)],
        [0, 1, 0],
        [math.sin(angle), 0, math.cos(angle)],
    ]
    viewmat[:3, 3] = [0.04, -0.02, 0.05]
    background = [0.2, 0.3, 0.1]
    rng = np.random.default_rng(seed + 100)
    weights = {
        "color": rng.uniform(-1, 1, (H * W, 3)),
        "alpha": rng.uniform(-1, 1, H * W),
        # gsplat's 2DGS depth is not the ray–surfel intersection's: colour and alpha only.
        "depth": rng.uniform(-1, 1, H * W) * (kind == "3dgs"),
    }
    q = p["quats"].detach().numpy()
    scene = {
        "kind": kind,
        "sh_degree": degree,
        "means": p["means"].detach().tolist(),
        "log_scales": p["log_scales"].detach().tolist(),
        "rotations": np.concatenate([q[:, 1:], q[:, :1]], axis=1).tolist(),  # x, y, z, w
        "opacity_logits": p["logits"].detach().tolist(),
        "sh": p["sh"].detach().reshape(-1, 3).tolist(),
        "camera": camera_json(viewmat),
        "background": background,
        "weights": {k: v.tolist() for k, v in weights.items()},
    }
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    run = cargo("run", "-q", "-p", "drema-e2e", "--example", "raster_backward", "--", str(path))
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    boxes = out["boxes"] if kind == "2dgs" else None
    color, alpha, depth = torch_render(p, degree, viewmat, background, kind, boxes)
    w = {k: torch.tensor(v) for k, v in weights.items()}
    loss = (w["color"] * color).sum() + (w["alpha"] * alpha).sum() + (w["depth"] * depth).sum()
    loss.backward()
    covered = alpha.detach().numpy() > 0.05
    assert covered.mean() > 0.3, "the scene fills the view"
    np.testing.assert_allclose(np.array(out["alpha"]), alpha.detach().numpy(), atol=1e-9)
    np.testing.assert_allclose(np.array(out["color"]), color.detach().numpy(), atol=1e-9)
    g = out["grad"]
    qg = np.array(g["rotations"])
    ours = {
        "means": np.array(g["means"]),
        "log_scales": np.array(g["log_scales"]),
        "quats": np.concatenate([qg[:, 3:], qg[:, :3]], axis=1),
        "logits": np.array(g["opacity_logits"]),
        "sh": np.array(g["sh"]).reshape(n, -1, 3),
    }
    if kind == "2dgs":
        ours["log_scales"][:, 2] = 0.0
        p["log_scales"].grad[:, 2] = 0.0
    for name, mine in ours.items():
        theirs = p[name].grad.numpy()
        scale = np.abs(theirs).max()
        err = np.abs(mine - theirs).max() / scale
        print(f"{kind} seed {seed}, degree {degree}, {name}: max |Δ| / max |g| = {err:.1e}")
        assert scale > 0 and err <= 1e-9, (name, err)  # both f64: agreement to rounding
