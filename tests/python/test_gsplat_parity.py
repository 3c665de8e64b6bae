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


def drema_render(tmp_path, ply, viewmat):
    camera = {
        "width": W,
        "height": H,
        "fx": FX,
        "fy": FY,
        "cx": CX - 0.5,
        "cy": CY - 0.5,
        "t_world_camera": np.linalg.inv(viewmat).reshape(-1).tolist(),
    }
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(camera))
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
