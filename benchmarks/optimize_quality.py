"""Point 3 of issue [16]: what the photometric optimisation buys on held-out scan views.

    python benchmarks/optimize_quality.py [--tasks place_cube,pick_cup] [--sensors clean,realistic]
        [--pybullet place_cube] [--iterations 300] [--downscale 1] [--out results-optimize/]

For every task and sensor it records the reference scan (`drema-cli tasks scan --sensor S`, or
`--wrist` for the sensor `wrist`: the arm moves the hand camera, so the robot is seen in a new
posture in every view; with `--pybullet`, PyBullet's TinyRenderer scan of the same scene through
`import ros2 --scan`), then
builds it with `drema-cli build --optimize`, which keeps every 8th view out of the fit and
measures it before and after at full resolution: PSNR, SSIM and depth error. Prints a Markdown
table (with the optimisation's seconds per object) and writes `quality.json` into `--out`.
Scans and worlds are kept there, so a rerun only builds what is missing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

from drema.pybullet_reality import _cli


def run(cmd: list[str]) -> str:
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return done.stdout


def scan(task: str, sensor: str, out: Path) -> None:
    if out.exists():
        return
    if sensor == "pybullet":
        from drema.pybullet_reality import PyBulletReality

        PyBulletReality().scan(task, out)
    elif sensor == "wrist":
        run([_cli(), "tasks", "scan", "--task", task, "--wrist", "--out", str(out)])
    else:
        run([_cli(), "tasks", "scan", "--task", task, "--sensor", sensor, "--out", str(out)])


def build(scan_file: Path, world: Path, iterations: int, downscale: int, packages=()) -> dict:
    manifest = world / "world.json"
    if not manifest.exists():
        started = time.monotonic()
        cmd = [_cli(), "build", str(scan_file), "--out", str(world), "--optimize",
               "--iterations", str(iterations), "--downscale", str(downscale)]  # fmt: skip
        for p in packages:  # PyBullet's Panda URDF names its meshes package://meshes/…
            cmd += ["--package-path", str(p)]
        run(cmd)
        print(f"  built {world} in {time.monotonic() - started:.0f} s", flush=True)
    return json.loads(manifest.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="place_cube,pick_cup,put_in_box")
    ap.add_argument("--sensors", default="clean,realistic")
    ap.add_argument("--pybullet", default="place_cube", help="tasks scanned by PyBullet too")
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--downscale", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("results-optimize"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cells = [(t, s) for t in args.tasks.split(",") if t for s in args.sensors.split(",") if s]
    cells += [(t, "pybullet") for t in args.pybullet.split(",") if t]
    saved = args.out / "quality.json"
    rows = json.loads(saved.read_text()) if saved.exists() else []
    for task, sensor in cells:
        name = f"{task}-{sensor}"
        print(f"{name}", flush=True)
        scan_file = args.out / f"{name}.mcap"
        scan(task, sensor, scan_file)
        packages = ()
        if sensor == "pybullet":
            from drema.pybullet_reality import PyBulletReality

            packages = PyBulletReality.package_path
        m = build(scan_file, args.out / name, args.iterations, args.downscale, packages)
        o = m["build"]["optimize"]
        objects = len(m["objects"])
        rows = [r for r in rows if (r["task"], r["sensor"]) != (task, sensor)]
        rows.append(
            {
                "task": task,
                "sensor": sensor,
                "objects": objects,
                "views": [o["train_views"], o["held_out_views"]],
                "iterations": o["iterations"],
                "downscale": o["downscale"],
                "gaussians": o["gaussians"],
                "seconds": o["seconds"],
                "seconds_per_object": o["seconds"] / max(objects, 1),
                "build_seconds": m["build"]["seconds"],
                "before": o["before"],
                "after": o["after"],
            }
        )
        saved.write_text(json.dumps(rows, indent=2))
    print()
    print("| task | scan | PSNR before → after (dB) | SSIM | depth error (mm) | s / object |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        b, a = r["before"], r["after"]
        print(
            f"| {r['task']} | {r['sensor']} | {b['psnr']:.2f} → {a['psnr']:.2f} "
            f"(+{a['psnr'] - b['psnr']:.2f}) | {b['ssim']:.3f} → {a['ssim']:.3f} | "
            f"{b['depth_error'] * 1e3:.1f} → {a['depth_error'] * 1e3:.1f} | "
            f"{r['seconds_per_object']:.0f} ({r['objects']} objects, {r['seconds']:.0f} s) |"
        )


if __name__ == "__main__":
    main()
