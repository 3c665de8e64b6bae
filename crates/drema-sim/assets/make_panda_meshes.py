"""The bundled Panda's visual meshes: pybullet_data's Franka Panda visual OBJ meshes (the
franka_description meshes, Apache-2.0), each material group coloured from the palette texture
it samples and decimated (quadric edge collapse) to a fraction of its triangles, written as
plain OBJ + MTL (no texture) into crates/drema-sim/assets/drema_panda/meshes/.

    pip install pybullet fast-simplification pillow numpy   # a scratch venv, not a dependency
    python crates/drema-sim/assets/make_panda_meshes.py [--keep 0.15]

(--keep: the fraction of the arm links' triangles kept; the hand and fingers are kept whole.)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import fast_simplification
import numpy as np
import pybullet_data
from PIL import Image

SOURCE = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes"
# pybullet_data draws link0 and link7 from their collision meshes (it ships no visual ones).
MESHES = {
    "link0": SOURCE / "collision" / "link0.obj",
    "link1": SOURCE / "visual" / "link1.obj",
    "link2": SOURCE / "visual" / "link2.obj",
    "link3": SOURCE / "visual" / "link3.obj",
    "link4": SOURCE / "visual" / "link4.obj",
    "link5": SOURCE / "visual" / "link5.obj",
    "link6": SOURCE / "visual" / "link6.obj",
    "link7": SOURCE / "collision" / "link7.obj",
    "hand": SOURCE / "visual" / "hand.obj",
    "finger": SOURCE / "visual" / "finger.obj",
}


def read_mtl(path: Path) -> dict[str, dict]:
    out: dict[str, dict] = {}
    cur = None
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        p = line.split()
        if not p:
            continue
        if p[0] == "newmtl":
            cur = out.setdefault(p[1], {"kd": (1.0, 1.0, 1.0), "map": None})
        elif cur is not None and p[0] == "Kd":
            cur["kd"] = tuple(float(v) for v in p[1:4])
        elif cur is not None and p[0] == "map_Kd":
            cur["map"] = path.parent / p[-1]
    return out


def read_obj(path: Path):
    """Vertices, UVs, and per material (name → list of (vertex index, uv index) triangles)."""
    v, vt, groups, mtllib = [], [], {}, None
    cur = "default"
    for line in path.read_text().splitlines():
        p = line.split()
        if not p:
            continue
        if p[0] == "v":
            v.append([float(x) for x in p[1:4]])
        elif p[0] == "vt":
            vt.append([float(x) for x in p[1:3]])
        elif p[0] == "usemtl":
            cur = p[1]
        elif p[0] == "mtllib":
            mtllib = path.parent / p[1]
        elif p[0] == "f":
            idx = []
            for c in p[1:]:
                parts = c.split("/")
                vi = int(parts[0]) - 1
                ti = int(parts[1]) - 1 if len(parts) > 1 and parts[1] else -1
                idx.append((vi, ti))
            for k in range(1, len(idx) - 1):
                groups.setdefault(cur, []).append((idx[0], idx[k], idx[k + 1]))
    return np.array(v), np.array(vt) if vt else np.zeros((0, 2)), groups, mtllib


def group_colour(tris, vt, material, textures) -> tuple[float, float, float]:
    kd = np.array(material.get("kd", (1.0, 1.0, 1.0)) if material else (1.0, 1.0, 1.0))
    tex = material.get("map") if material else None
    if tex is None or len(vt) == 0:
        return tuple(kd)
    if tex not in textures:
        textures[tex] = np.asarray(Image.open(tex).convert("RGB"), dtype=np.float64) / 255.0
    img = textures[tex]
    h, w = img.shape[:2]
    uv = np.array([vt[t[k][1]] for t in tris for k in range(3) if t[k][1] >= 0])
    if len(uv) == 0:
        return tuple(kd)
    x = np.clip((uv[:, 0] % 1.0) * (w - 1), 0, w - 1).astype(int)
    y = np.clip((1.0 - uv[:, 1] % 1.0) * (h - 1), 0, h - 1).astype(int)
    return tuple(np.median(img[y, x], axis=0) * kd)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keep", type=float, default=0.15, help="fraction of triangles kept")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "drema_panda" / "meshes")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    textures: dict = {}
    total = [0, 0]
    for name, src in MESHES.items():
        v, vt, groups, mtllib = read_obj(src)
        materials = read_mtl(mtllib) if mtllib else {}
        obj = [f"# {name}: {src.parent.name}/{src.name} of pybullet_data's franka_panda, decimated",
               f"mtllib {name}.mtl"]  # fmt: skip
        mtl = []
        base = 0
        colours: dict[tuple, str] = {}
        for gname, tris in groups.items():
            faces = np.array([[t[0][0], t[1][0], t[2][0]] for t in tris])
            used, inverse = np.unique(faces, return_inverse=True)
            pts = v[used]
            f = inverse.reshape(-1, 3)
            # The hand and fingers are kept whole: a wrist camera sees them from centimetres.
            whole = name in ("hand", "finger") or len(f) <= 200
            target = 0.0 if whole else 1.0 - args.keep
            if target > 0:
                pts, f = fast_simplification.simplify(pts.astype(np.float32), f, target)
            colour = tuple(
                round(float(c), 3) for c in group_colour(tris, vt, materials.get(gname), textures)
            )
            if colour not in colours:
                colours[colour] = f"m{len(colours)}"
                mtl += [f"newmtl {colours[colour]}", "Kd {:.3f} {:.3f} {:.3f}".format(*colour), ""]
            obj.append(f"usemtl {colours[colour]}")
            obj += [f"v {p[0]:.5f} {p[1]:.5f} {p[2]:.5f}" for p in pts]
            obj += [f"f {a + base + 1} {b + base + 1} {c + base + 1}" for a, b, c in f]
            base += len(pts)
            total[0] += len(tris)
            total[1] += len(f)
        (args.out / f"{name}.obj").write_text("\n".join(obj) + "\n")
        (args.out / f"{name}.mtl").write_text("\n".join(mtl))
        kept = sum(1 for line in obj if line.startswith("f "))
        print(f"{name}: {sum(len(t) for t in groups.values())} → {kept} triangles, {colours}")
    print(f"total {total[0]} → {total[1]} triangles")


if __name__ == "__main__":
    main()
