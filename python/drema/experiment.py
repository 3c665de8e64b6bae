"""Does imagination pay off? The policy-learning experiment (DreMa's Table 1, docs/experiment.md):
``python -m drema.experiment --tasks slide_block,place_cube,pick_cup,put_in_box --out results/``.

Per task: record one expert demo per variation (``--demos N`` for more), scan each demo's scene
and build its world model, imagine each demo (the paper's 37-transform grid plus seeded random
transforms), render the invariant-augmentation baseline through the same path (the original
replayed with random table patches, table colour and distractor cubes), then train policies
under each condition and evaluate them closed-loop in the same reality, out of distribution
(the held-out region of docs/tasks.md) and in distribution. The reality (``--reality``,
:mod:`drema.reality`) is drema's reference suite or PyBullet (pybullet_data's Panda, PyBullet's
physics and renderer): drema sees only the demos and scans it writes. Conditions:

- ``a`` original demos only; ``b`` original + invariant augmentations; ``c`` original +
  imagined; ``d`` imagined only;
- ``c_translation``, ``c_environment_rotation``, ``c_object_rotation``: original + the imagined
  episodes of one transform kind (the ablation, on ``--ablation-tasks``).

Every stage and every (task, condition, policy, seed) cell is written when done (under
``OUT/stages`` and ``OUT/cells``), so a run cut off picks up where it stopped and never
recomputes a finished cell. The results go to ``OUT/results.json``, ``OUT/report.md`` and
``OUT/success.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import platform
import shlex
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

import drema
import drema.tasks
from drema.eval import ModelPolicy
from drema.features import FeatureCache
from drema.heatmap import Augmentation, HeatmapPolicy, TopDownGrid
from drema.reality import REALITIES, ExpertPolicy, reality_of
from drema.results import CellStore, wilson_interval
from drema.tasks import VARIATIONS
from drema.torch import KeyframeDataset, transform_kind
from drema.train import fit, make_policy, save

CONDITIONS = ("a", "b", "c", "d")
ABLATION = ("c_translation", "c_environment_rotation", "c_object_rotation")
# The workspace the experiment's heatmap covers: every reference-task placement, in and out of
# distribution (docs/tasks.md), with room for the keyframes around them; 48 cells of 1.46 cm.
GRID = TopDownGrid(x0=0.15, x1=0.85, y0=-0.35, y1=0.35, cells=48)
STAGES = (
    "record demos",
    "scan and build",
    "generate augmented",
    "generate imagined_grid",
    "generate imagined_random",
    "cache original",
    "cache augmented",
    "cache imagined",
    "ceiling",
)
CONDITION_NAMES = {
    "a": "original only",
    "b": "original + invariant augmentations",
    "c": "original + imagined",
    "d": "imagined only",
    "c_translation": "original + imagined translations",
    "c_environment_rotation": "original + imagined environment rotations",
    "c_object_rotation": "original + imagined object rotations",
}


@dataclass
class Settings:
    """Everything that decides the numbers (stored in results.json)."""

    tasks: list[str]
    reality: str = "reference"
    demos_per_variation: int = 1
    demos: int = 0  # total demos when > 0 (variations cycling), else demos_per_variation each
    seeds: int = 2
    policies: list[str] = field(default_factory=lambda: ["heatmap", "cnn"])
    cnn_conditions: list[str] = field(default_factory=lambda: ["a", "c"])
    conditions: list[str] = field(default_factory=lambda: list(CONDITIONS))
    ablation_tasks: list[str] = field(default_factory=lambda: ["slide_block", "place_cube"])
    random_transforms: int = 20
    grid: bool = True
    replays: int = 12
    steps: int = 600
    # The training rule: with epochs > 0 a cell trains max(steps, epochs × samples / batch)
    # steps, at most max_steps (the same rule for every condition; a fixed step count gives the
    # larger datasets fewer passes). 0: `steps` for every cell.
    epochs: float = 0.0
    max_steps: int = 4000
    # PerAct's training-time augmentation (drema.heatmap.Augmentation) for the heatmap policy,
    # every condition alike: yaw in ±augment_yaw degrees about the grid centre, shift in
    # ±augment_shift metres. 0 and 0: none (the runs before 2026-12-24 evening).
    augment_yaw: float = 0.0
    augment_shift: float = 0.0
    # False: the heatmap policy reads only the gripper flag of the state (PerAct's proprio),
    # not the joint positions.
    joint_state: bool = True
    # True: the heatmap policy also reads the previous keyframe (its position and yaw).
    previous_keyframe: bool = False
    # drema.train.fit's precision (float32 or bfloat16 autocast) and learning-rate schedule
    # (constant or cosine decay to 0); the defaults are the runs before 2026-12-25.
    precision: str = "float32"
    lr_schedule: str = "constant"
    # build --optimize's iterations for every world model (0: the surfel initialisation as it
    # is, the runs before 2026-12-25 afternoon); issue [16] point 5 compares the two.
    optimize: int = 0
    # PyBullet reality: import its bags without pybullet_data's URDF, so the world models use
    # drema's bundled Panda (issue [16] point 4: what a user who passes no URDF gets).
    bundled_robot: bool = False
    batch_size: int = 16
    lr: float = 2e-3
    ood_episodes: int = 25
    id_episodes: int = 10
    image_size: int = 128
    eval_seed: int = 10_000
    train_scenes: bool = True
    ceiling: bool = True
    multi_task: bool = False
    threads: int = 2


def quick_settings(tasks: list[str]) -> Settings:
    """``--quick``: one task, one seed, one demo, a few transforms, steps and episodes — the
    whole pipeline in CI minutes; it proves the plumbing, not the result."""
    return Settings(
        tasks=tasks[:1],
        demos=1,
        seeds=1,
        policies=["heatmap", "cnn"],
        cnn_conditions=["a"],
        ablation_tasks=[],
        random_transforms=4,
        grid=False,
        replays=2,
        steps=6,
        augment_yaw=180.0,
        augment_shift=0.1,
        joint_state=False,
        previous_keyframe=True,
        ood_episodes=2,
        id_episodes=1,
        image_size=64,
    )


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def _fresh(path: Path) -> Path:
    """A clean temporary sibling of ``path`` (a killed run's leftover is removed)."""
    tmp = path.with_name(path.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    return tmp


class TaskRun:
    """The stages of one task, each done once (``OUT/stages``) and timed."""

    def __init__(self, out: Path, task: str, s: Settings, stages: CellStore) -> None:
        self.out, self.task, self.s, self.stages = out / task, task, s, stages
        self.root = out
        self.reality = reality_of(s.reality, s.image_size, s.bundled_robot)
        self.out.mkdir(parents=True, exist_ok=True)

    def stage(self, name: str, compute: Any) -> dict[str, Any]:
        def timed() -> dict[str, Any]:
            log(f"{self.task}: {name} …")
            start = time.time()
            result = compute()
            result["wall_s"] = round(time.time() - start, 2)
            log(f"{self.task}: {name} done in {result['wall_s']:.1f} s")
            return result

        return self.stages.run(timed, task=self.task, stage=name)

    # -- data ---------------------------------------------------------------------------------

    def demos(self) -> list[Path]:
        def record() -> dict[str, Any]:
            final = self.out / "demos"
            tmp = _fresh(final)
            n = self.s.demos or VARIATIONS[self.task] * self.s.demos_per_variation
            files = self.reality.record(self.task, tmp, n, seed=0, size=self.s.image_size)
            if final.exists():
                shutil.rmtree(final)
            tmp.rename(final)
            return {"asked": n, "recorded": len(files)}

        self.stage("record demos", record)
        return sorted((self.out / "demos").glob("*.mcap"))

    def max_keyframes(self) -> int:
        """The evaluation's keyframe budget: the longest demo's keyframes and 2 more."""
        return max(len(drema.inspect(d)["keyframes"]) for d in self.demos()) + 2

    def meta(self) -> dict[str, Any]:
        """What a policy of this task needs besides its weights: the demos' cameras and joint
        names, and the keyframe budget."""
        first = KeyframeDataset(self.demos()[:1])
        return {
            "cameras": first.cameras,
            "joint_names": first.joint_names,
            "max_keyframes": self.max_keyframes(),
        }

    @staticmethod
    def demo_seed(demo: Path) -> int:
        return int(demo.stem.rsplit("_", 1)[1])

    def worlds(self, demos: list[Path]) -> None:
        def scan_and_build() -> dict[str, Any]:
            times: dict[str, float] = {"scan_s": 0.0, "build_s": 0.0}
            for demo in demos:
                seed = self.demo_seed(demo)
                world = self.out / "worlds" / f"{seed:06d}"
                if world.exists():
                    continue
                world.parent.mkdir(parents=True, exist_ok=True)
                scan = self.out / "worlds" / f"{seed:06d}.scan.mcap"
                start = time.time()
                self.reality.scan(
                    self.task, scan, seed=seed, variation=seed % VARIATIONS[self.task]
                )
                times["scan_s"] += time.time() - start
                start = time.time()
                tmp = _fresh(world)
                with package_path(self.reality.package_path):
                    drema.build(scan, tmp, optimize=self.s.optimize or False)
                tmp.rename(world)
                times["build_s"] += time.time() - start
                scan.unlink()
            return {k: round(v, 2) for k, v in times.items()}

        self.stage("scan and build", scan_and_build)

    def generate(self, demos: list[Path], kind: str, options: str) -> list[Path]:
        """One dataset per demo under ``OUT/<task>/<kind>/<seed>`` (generate is resumable)."""

        def run() -> dict[str, Any]:
            accepted = candidates = 0
            for demo in demos:
                seed = self.demo_seed(demo)
                dataset = drema.generate(
                    self.out / "worlds" / f"{seed:06d}",
                    [demo],
                    self.out / kind / f"{seed:06d}",
                    options=options.replace("SEED", str(seed)),
                )
                candidates += len(dataset["candidates"])
                accepted += sum(r["accepted"] for r in dataset["candidates"])
            return {"candidates": candidates, "accepted": accepted}

        self.stage(f"generate {kind}", run)
        return [self.out / kind / f"{self.demo_seed(d):06d}" for d in demos]

    def caches(self) -> dict[str, FeatureCache]:
        """The policies' inputs of every source, read once (``OUT/<task>/cache/*.pt``)."""
        demos = self.demos()
        self.worlds(demos)
        sources: dict[str, list[Path]] = {"original": [self.out / "demos"]}
        if "b" in self.s.conditions:
            sources["augmented"] = self.generate(
                demos,
                "augmented",
                f'seed = SEED\n[candidates]\nkind = "replays"\ncount = {self.s.replays}\n'
                "[augment]\npatches = 3\ntable_color = true\ndistractors = 2\n",
            )
        imagined: list[Path] = []
        if self.s.grid:
            imagined += self.generate(
                demos, "imagined_grid", 'seed = SEED\n[candidates]\nkind = "grid"\n'
            )
        if self.s.random_transforms:
            imagined += self.generate(
                demos,
                "imagined_random",
                f'seed = SEED\n[candidates]\nkind = "random"\ncount = {self.s.random_transforms}\n',
            )
        sources["imagined"] = imagined
        grid = GRID
        out: dict[str, FeatureCache] = {}
        for name, dirs in sources.items():
            path = self.out / "cache" / f"{name}.pt"

            def read(dirs: list[Path] = dirs, path: Path = path) -> dict[str, Any]:
                path.parent.mkdir(parents=True, exist_ok=True)
                data = KeyframeDataset(dirs)
                cache = FeatureCache.of(data, grid, images=True, workers=0)
                cache.save(os.fspath(path))
                return {"episodes": len(data.files), "samples": len(cache)}

            self.stage(f"cache {name}", read)
            out[name] = FeatureCache.load(os.fspath(path))
        kinds: dict[str, str] = {}
        for d in imagined:
            manifest = json.loads((d / "dataset.json").read_text())
            for r in manifest["candidates"]:
                if r["accepted"]:
                    kinds[os.path.join(os.fspath(d), r["file"])] = transform_kind(r["transform"])
        self.kinds = kinds
        return out

    def training_set(self, condition: str, c: dict[str, FeatureCache]) -> FeatureCache:
        if condition == "a":
            return c["original"]
        if condition == "b":
            return FeatureCache.concat([c["original"], c["augmented"]])
        if condition == "c":
            return FeatureCache.concat([c["original"], c["imagined"]])
        if condition == "d":
            return c["imagined"]
        kind = condition.removeprefix("c_")
        files = {f for f, k in self.kinds.items() if k == kind}
        return FeatureCache.concat([c["original"], c["imagined"].episodes_of(files)])

    def ceiling(self, max_keyframes: int) -> dict[str, Any]:
        """The scripted expert on the cells' own test scenes, closed-loop in this reality: its
        keyframes as they are, and through the heatmap policy's action coding (encode →
        decode on the experiment's grid) — what any policy answering in those bins can reach."""

        def run() -> dict[str, Any]:
            s = self.s
            result: dict[str, Any] = {}
            for name, grid in (("expert", None), ("expert_coded", GRID)):
                for placement, n in (("ood", s.ood_episodes), ("id", s.id_episodes)):
                    successes = episodes = 0
                    reasons: list[str] = []
                    for seed in range(s.seeds):
                        first = s.eval_seed + 1000 * seed
                        policy = ExpertPolicy(self.task, first, placement, grid)
                        r = self.reality.evaluate(
                            policy, self.task, n, first, placement, max_keyframes, s.image_size
                        )
                        successes += sum(o["success"] for o in r["outcomes"])
                        episodes += n
                        reasons += [o["reason"] for o in r["outcomes"] if not o["success"]]
                    result[f"{name}_{placement}"] = {
                        "successes": successes, "episodes": episodes, "failures": reasons[:5],
                    }  # fmt: skip
            return result

        return self.stage("ceiling", run)

    # -- cells --------------------------------------------------------------------------------

    def cell(
        self, condition: str, policy: str, seed: int, c: dict[str, FeatureCache], meta: dict
    ) -> dict[str, Any]:
        s = self.s
        data = self.training_set(condition, c)
        torch.manual_seed(seed)
        model = make_policy(
            policy, len(meta["cameras"]), len(meta["joint_names"]) + 1, GRID,
            joint_state=s.joint_state, previous_keyframe=s.previous_keyframe,
        )  # fmt: skip
        start = time.time()
        steps = training_steps(s, len(data))
        losses = fit(model, data, steps, s.batch_size, s.lr, seed, **fit_options(s))
        train_s = time.time() - start
        result: dict[str, Any] = {
            "steps": steps,
            "samples": len(data),
            "episodes": len(data.files),
            "train_s": round(train_s, 2),
            "final_loss": sum(losses[-10:]) / len(losses[-10:]),
        }
        checkpoints = self.out / "checkpoints"
        checkpoints.mkdir(exist_ok=True)
        save(
            model,
            policy,
            meta["cameras"],
            meta["joint_names"],
            [s.image_size, s.image_size],
            checkpoints / f"{condition}_{policy}_{seed}.pt",
        )
        # What the policy makes of the same states in the reference renderer's images (the
        # original demos) and in the splats' (the world model's identity replays of them).
        identity = {f for f, k in self.kinds.items() if k == "identity"}
        result["offline"] = {
            "reality": offline_errors(model, c["original"]),
            "splats": offline_errors(model, c["imagined"].episodes_of(identity)),
        }
        policy_fn = ModelPolicy(model, meta)
        # "train": the demos' own scenes (seeds 0…, as recorded) — can the policy redo what it
        # was shown?
        demos = len(c["original"].files)
        for placement, n, first in (
            ("ood", s.ood_episodes, s.eval_seed + 1000 * seed),
            ("id", s.id_episodes, s.eval_seed + 1000 * seed),
            ("train", demos if s.train_scenes else 0, 0),
        ):
            if n == 0:
                continue
            start = time.time()
            r = self.reality.evaluate(
                policy_fn,
                self.task,
                n,
                first,
                "id" if placement == "train" else placement,
                meta["max_keyframes"],
                s.image_size,
            )
            successes = sum(o["success"] for o in r["outcomes"])
            result[placement] = {
                "successes": successes,
                "episodes": n,
                "eval_s": round(time.time() - start, 2),
                "outcomes": [
                    [o["seed"], bool(o["success"]), o["keyframes"]] for o in r["outcomes"]
                ],
            }
        return result


class package_path:
    """Within the block, ``DREMA_PACKAGE_PATH`` starts with ``roots``: where the reality's
    robot URDF finds its ``package://`` meshes when drema builds from its scan."""

    def __init__(self, roots: Any) -> None:
        self.roots = [os.fspath(r) for r in roots]

    def __enter__(self) -> None:
        self.old = os.environ.get("DREMA_PACKAGE_PATH")
        if self.roots:
            os.environ["DREMA_PACKAGE_PATH"] = os.pathsep.join(
                self.roots + ([self.old] if self.old else [])
            )

    def __exit__(self, *exc: Any) -> None:
        if self.old is None:
            os.environ.pop("DREMA_PACKAGE_PATH", None)
        else:
            os.environ["DREMA_PACKAGE_PATH"] = self.old


def fit_options(s: Settings) -> dict[str, Any]:
    """The settings' :func:`drema.train.fit` options: the heatmap policy's training-time
    augmentation, the precision and the learning-rate schedule."""
    return {
        "augmentation": Augmentation(s.augment_yaw, s.augment_shift),
        "precision": s.precision,
        "schedule": s.lr_schedule,
    }


def training_steps(s: Settings, samples: int) -> int:
    """Steps for a training set of ``samples`` under the settings' rule."""
    if s.epochs <= 0:
        return s.steps
    return min(s.max_steps, max(s.steps, math.ceil(s.epochs * samples / s.batch_size)))


def offline_errors(model: torch.nn.Module, cache: FeatureCache) -> dict[str, float] | None:
    """The policy's next-keyframe predictions on ``cache``'s samples against their actions:
    mean and median TCP position error (metres) and gripper-flag accuracy."""
    if len(cache) == 0:
        return None
    t = cache.tensors
    rows = torch.arange(len(cache))
    with torch.no_grad():
        x = t["grid"] if isinstance(model, HeatmapPolicy) else t["images"]
        if isinstance(model, HeatmapPolicy) and model.previous_keyframe:
            got = model.act(x.float(), cache.conditioning(rows), cache.previous_actions(rows))
        else:
            got = model.act(x.float(), cache.conditioning(rows))
    error = (got[:, :3] - t["action"][:, :3]).norm(dim=1)
    gripper = (got[:, 7] == t["action"][:, 7]).float().mean()
    return {
        "samples": len(cache),
        "position_error_mean_m": round(float(error.mean()), 5),
        "position_error_median_m": round(float(error.median()), 5),
        "gripper_accuracy": round(float(gripper), 4),
    }


# docs/tasks.md: in-distribution placements and the out-of-distribution rectangle around them.
ID_REGION = ((0.35, 0.60), (-0.20, 0.20))
OOD_REGION = ((0.30, 0.72), (-0.30, 0.30))


def coverage(out: Path, task: str, radius: float = 0.05) -> dict[str, float] | None:
    """How much of the held-out region the training data's object start positions reach: the
    fraction of the out-of-distribution area (1 cm grid) within ``radius`` metres of where some
    object started in a training episode — the demos alone (their identity replays) and the
    demos with every accepted imagined episode."""
    import numpy as np

    starts: dict[str, list[list[float]]] = {"original": [], "imagined": []}
    for kind in ("imagined_grid", "imagined_random"):
        for manifest in sorted((out / task / kind).glob("*/dataset.json")):
            for r in json.loads(manifest.read_text())["candidates"]:
                if not r["accepted"]:
                    continue
                xy = [p[:2] for p in r["objects"].values()]
                starts["imagined"] += xy
                if transform_kind(r["transform"]) == "identity":
                    starts["original"] += xy
    if not starts["original"]:
        return None
    (x0, x1), (y0, y1) = OOD_REGION
    (i0, i1), (j0, j1) = ID_REGION
    x, y = np.meshgrid(np.arange(x0, x1, 0.01) + 0.005, np.arange(y0, y1, 0.01) + 0.005)
    held_out = ~((x >= i0) & (x <= i1) & (y >= j0) & (y <= j1))
    cells = np.stack([x[held_out], y[held_out]], axis=1)
    result = {}
    for name, xy in starts.items():
        p = np.asarray(xy)
        d = np.sqrt(((cells[:, None, :] - p[None, :, :]) ** 2).sum(-1)).min(1)
        result[name] = float((d <= radius).mean())
    return result


def cells_of(s: Settings, task: str) -> list[tuple[str, str, int]]:
    out = []
    conditions = list(s.conditions)
    if task in s.ablation_tasks:
        conditions += list(ABLATION)
    for seed in range(s.seeds):
        for policy in s.policies:
            for condition in conditions:
                if policy == "cnn" and condition not in s.cnn_conditions:
                    continue
                out.append((condition, policy, seed))
    return out


def summarise(out: Path, s: Settings, cells: CellStore, stages: CellStore) -> dict[str, Any]:
    """Pools each (task, condition, policy) over seeds: successes, episodes, Wilson interval."""
    table: dict[str, dict[str, Any]] = {}
    for key, r in cells.cells():
        if key["task"] not in s.tasks:  # "multi" cells: summarise_multi
            continue
        row = table.setdefault(f"{key['task']}|{key['condition']}|{key['policy']}", {
            "task": key["task"], "condition": key["condition"], "policy": key["policy"],
            "seeds": [], "train_s": [], "samples": r["samples"],
        })  # fmt: skip
        row["seeds"].append(key["seed"])
        row["train_s"].append(r["train_s"])
        for source, v in r.get("offline", {}).items():
            if v is not None:
                row.setdefault("offline", {}).setdefault(source, []).append(v)
        for placement in ("ood", "id", "train"):
            if placement in r:
                p = row.setdefault(placement, {"successes": 0, "episodes": 0, "eval_s": 0.0})
                p["successes"] += r[placement]["successes"]
                p["episodes"] += r[placement]["episodes"]
                p["eval_s"] += r[placement]["eval_s"]
    for row in table.values():
        for source, vs in row.get("offline", {}).items():
            row["offline"][source] = {
                k: sum(v[k] for v in vs) / len(vs) for k in vs[0] if k != "samples"
            }
        for placement in ("ood", "id", "train"):
            if placement in row:
                p = row[placement]
                p["rate"] = p["successes"] / p["episodes"]
                p["wilson95"] = list(wilson_interval(p["successes"], p["episodes"]))
    averages: dict[str, dict[str, float]] = {}
    for policy in s.policies:
        for condition in list(s.conditions) + list(ABLATION):
            for placement in ("ood", "id", "train"):
                rates = [
                    r[placement]["rate"]
                    for r in table.values()
                    if r["policy"] == policy and r["condition"] == condition and placement in r
                ]
                tasks = {
                    r["task"]
                    for r in table.values()
                    if r["policy"] == policy and r["condition"] == condition
                }
                if rates and (condition in ABLATION or tasks == set(s.tasks)):
                    averages.setdefault(f"{policy}|{condition}", {})[placement] = sum(rates) / len(
                        rates
                    )
    ceiling = {
        k["task"]: {n: v for n, v in r.items() if n != "wall_s"}
        for k, r in stages.cells()
        if k["stage"] == "ceiling" and k["task"] in s.tasks
    }
    summary = {
        "reality": s.reality,
        "multi_task": summarise_multi(s, cells),
        "ceiling": ceiling,
        "coverage": {t: coverage(out, t) for t in s.tasks},
        "settings": s.__dict__,
        "rows": sorted(table.values(), key=lambda r: (r["policy"], r["task"], r["condition"])),
        "averages": averages,
        "stages": sorted(
            (dict(k, **v) for k, v in stages.cells() if k["task"] in s.tasks),
            key=lambda st: (s.tasks.index(st["task"]), STAGES.index(st["stage"])),
        ),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
        },
    }
    return summary


def ratio(
    averages: dict[str, dict[str, float]], policy: str, placement: str = "ood"
) -> float | None:
    a = averages.get(f"{policy}|a", {}).get(placement)
    c = averages.get(f"{policy}|c", {}).get(placement)
    if a is None or c is None:
        return None
    return float("inf") if a == 0 and c > 0 else (c / a if a > 0 else None)


def compute_minutes(summary: dict[str, Any]) -> float:
    """The wall time of every stage, training and evaluation, summed (minutes): the whole
    experiment's cost however many processes shared it."""
    seconds = sum(st["wall_s"] for st in summary["stages"])
    for r in summary["rows"]:
        seconds += sum(r["train_s"])
        seconds += sum(r[p]["eval_s"] for p in ("ood", "id", "train") if p in r)
    return seconds / 60


def report(summary: dict[str, Any], command: str, wall_s: float) -> str:
    """The results as Markdown: per task and condition with Wilson 95 % intervals, averages,
    the (c)/(a) ratio, stage wall times, the command and the machine."""
    s = summary["settings"]
    lines = [
        f"# Policy-learning experiment: results ({summary.get('reality', 'reference')} reality)",
        "",
        f"Command: `{command}`  ",
        f"Wall time: {wall_s / 60:.1f} min (this invocation; cells already done were not rerun)  ",
        f"Compute in its stages and cells, one after another: {compute_minutes(summary):.1f} min  ",
        "Machine: {platform}, {cpus} CPUs, Python {python}, torch {torch} "
        "({torch_threads} threads)".format(**summary["machine"]),
        "",
        (
            f"Per cell: max({s['steps']}, {s['epochs']:g} epochs) training steps of "
            f"{s['batch_size']} (at most {s['max_steps']}); "
            if s.get("epochs", 0) > 0
            else f"Per cell: {s['steps']} training steps of {s['batch_size']}; "
        )
        + (
            f"heatmap samples augmented by a yaw in ±{s['augment_yaw']:g}° and a shift in "
            f"±{s['augment_shift']:g} m each time they are drawn; "
            if s.get("augment_yaw", 0) > 0 or s.get("augment_shift", 0) > 0
            else ""
        )
        + (
            f"{s.get('precision', 'float32')}, learning rate {s['lr']:g} "
            f"({s.get('lr_schedule', 'constant')}); "
        )
        + f"{s['ood_episodes']} out-of-distribution and {s['id_episodes']} in-distribution test "
        f"episodes per training seed, {s['seeds']} seeds (pooled below: "
        f"{s['ood_episodes'] * s['seeds']} and {s['id_episodes'] * s['seeds']} episodes).",
        "",
    ]
    for policy in s["policies"]:
        rows = [r for r in summary["rows"] if r["policy"] == policy]
        if not rows:
            continue
        lines += [
            f"## {policy} policy",
            "",
            "| task | condition | training samples | OOD success [95 % CI] "
            "| ID success [95 % CI] | the demos' own scenes |",
            "|---|---|---|---|---|---|",
        ]
        for r in rows:
            cells = []
            for placement in ("ood", "id", "train"):
                p = r.get(placement)
                cells.append(
                    "–"
                    if p is None
                    else f"{p['successes']}/{p['episodes']} = {100 * p['rate']:.0f} % "
                    f"[{100 * p['wilson95'][0]:.0f}, {100 * p['wilson95'][1]:.0f}]"
                )
            name = f"({r['condition']}) {CONDITION_NAMES[r['condition']]}"
            lines.append(f"| {r['task']} | {name} | {r['samples']} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "| average over the tasks | OOD | ID | the demos' own scenes |",
            "|---|---|---|---|",
        ]
        for condition in list(CONDITIONS) + list(ABLATION):
            a = summary["averages"].get(f"{policy}|{condition}")
            if a:
                cells = [f"{100 * a[k]:.1f} %" if k in a else "–" for k in ("ood", "id", "train")]
                lines.append(
                    f"| ({condition}) {CONDITION_NAMES[condition]} | " + " | ".join(cells) + " |"
                )
        offline = [r for r in rows if "offline" in r]
        if offline:
            lines += [
                "",
                "What the policy predicts for the demos' states, seen in the "
                "reality's own images and in the world model's splats (its identity "
                "replays): mean TCP position error of the next keyframe, gripper-flag accuracy "
                "(mean over seeds).",
                "",
                "| task | condition | position error, reality | position error, splats "
                "| gripper, reality | gripper, splats |",
                "|---|---|---|---|---|---|",
            ]
            for r in offline:
                o = r["offline"]
                re_, sp = o.get("reality"), o.get("splats")
                if re_ is None or sp is None:
                    continue
                lines.append(
                    f"| {r['task']} | ({r['condition']}) | "
                    f"{100 * re_['position_error_mean_m']:.1f} cm | "
                    f"{100 * sp['position_error_mean_m']:.1f} cm | "
                    f"{100 * re_['gripper_accuracy']:.0f} % | "
                    f"{100 * sp['gripper_accuracy']:.0f} % |"
                )
        q = ratio(summary["averages"], policy)
        if q is not None:
            lines += ["", f"Ratio (c)/(a), out of distribution: **{q:.2f}**"]
        lines.append("")
    multi = summary.get("multi_task") or {}
    if multi:
        lines += [
            "## One policy for every task",
            "",
            "A single heatmap policy trained on every task's data at once "
            f"({s['steps']} steps × the number of tasks), evaluated on each task.",
            "",
            "| condition | training samples | "
            + " | ".join(f"{t}, OOD" for t in s["tasks"])
            + " | average OOD | average ID |",
            "|---|---|" + "---|" * len(s["tasks"]) + "---|---|",
        ]
        for condition, row in sorted(multi.items()):
            cells_ = []
            for t in s["tasks"]:
                p = row["tasks"].get(t, {}).get("ood")
                cells_.append(
                    "–"
                    if p is None
                    else f"{p['successes']}/{p['episodes']} = {100 * p['rate']:.0f} % "
                    f"[{100 * p['wilson95'][0]:.0f}, {100 * p['wilson95'][1]:.0f}]"
                )
            avg = row.get("average", {})
            lines.append(
                f"| ({condition}) {CONDITION_NAMES[condition]} | {row['samples']} | "
                + " | ".join(cells_)
                + " | "
                + " | ".join(f"{100 * avg[k]:.1f} %" if k in avg else "–" for k in ("ood", "id"))
                + " |"
            )
        lines.append("")
    ceiling = summary.get("ceiling", {})
    if ceiling:
        lines += [
            "## The ceiling: the scripted expert on the same test scenes",
            "",
            "Its own keyframes, and the same keyframes through the heatmap policy's action "
            "coding (encode → decode): a policy answering in those bins cannot do better.",
            "",
            "| task | expert, OOD | expert through the coding, OOD | expert, ID "
            "| expert through the coding, ID |",
            "|---|---|---|---|---|",
        ]
        for t, c in ceiling.items():
            cells = []
            for k in ("expert_ood", "expert_coded_ood", "expert_id", "expert_coded_id"):
                v = c.get(k)
                cells.append(
                    "–"
                    if not v
                    else f"{v['successes']}/{v['episodes']} = "
                    f"{100 * v['successes'] / max(v['episodes'], 1):.0f} %"
                )
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
        lines.append("")
    cov = {t: c for t, c in summary.get("coverage", {}).items() if c}
    if cov:
        lines += [
            "## Coverage of the held-out region",
            "",
            "The fraction of the out-of-distribution area within 5 cm of where some object "
            "started in a training episode.",
            "",
            "| task | the demos | the demos + imagined |",
            "|---|---|---|",
        ]
        for t, c in cov.items():
            lines.append(f"| {t} | {100 * c['original']:.0f} % | {100 * c['imagined']:.0f} % |")
        lines.append("")
    lines += [
        "## Stage wall times",
        "",
        "| task | stage | wall time | detail |",
        "|---|---|---|---|",
    ]
    for st in summary["stages"]:
        detail = ", ".join(
            f"{k} {v}" for k, v in st.items() if k not in ("task", "stage", "wall_s")
        )
        if st["stage"] == "ceiling":
            detail = "see the ceiling table"
        lines.append(f"| {st['task']} | {st['stage']} | {st['wall_s']:.1f} s | {detail} |")
    train = [(r["policy"], t) for r in summary["rows"] for t in r["train_s"]]
    lines += [
        "",
        "| policy | cells | training time per cell (mean) | training samples per second | "
        "time per epoch of (c) | evaluation episodes per minute |",
        "|---|---|---|---|---|---|",
    ]
    for policy in s["policies"]:
        ts = [t for p, t in train if p == policy]
        evaluations = [
            r[pl]
            for r in summary["rows"]
            if r["policy"] == policy
            for pl in ("ood", "id")
            if pl in r
        ]
        episodes = sum(e["episodes"] for e in evaluations)
        seconds = sum(e["eval_s"] for e in evaluations)
        if ts:
            rate = s["steps"] * s["batch_size"] / (sum(ts) / len(ts))
            c_rows = [
                r["samples"]
                for r in summary["rows"]
                if r["policy"] == policy and r["condition"] == "c"
            ]
            epoch = f"{sum(c_rows) / len(c_rows) / rate:.1f} s" if c_rows else "–"
            lines.append(
                f"| {policy} | {len(ts)} | {sum(ts) / len(ts):.1f} s | {rate:.0f} | {epoch} | "
                f"{60 * episodes / max(seconds, 1e-9):.1f} |"
            )
    return "\n".join(lines) + "\n"


def bar_chart(summary: dict[str, Any], path: Path) -> None:
    """Success out of distribution per task and condition (Wilson 95 % error bars) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = summary["settings"]
    policies = [p for p in s["policies"] if any(r["policy"] == p for r in summary["rows"])]
    fig, axes = plt.subplots(len(policies), 1, figsize=(10, 3.6 * len(policies)), squeeze=False)
    conditions = list(CONDITIONS) + list(ABLATION)
    colours = ["#7f7f7f", "#ff7f0e", "#1f77b4", "#9467bd", "#17becf", "#2ca02c", "#bcbd22"]
    for ax, policy in zip(axes[:, 0], policies):
        tasks = s["tasks"] + ["average"]
        width = 0.8 / len(conditions)
        for k, condition in enumerate(conditions):
            xs, ys, lo, hi = [], [], [], []
            for t, task in enumerate(tasks):
                if task == "average":
                    a = summary["averages"].get(f"{policy}|{condition}", {}).get("ood")
                    if a is None:
                        continue
                    xs.append(t), ys.append(a), lo.append(0), hi.append(0)
                    continue
                row = next(
                    (r for r in summary["rows"] if r["policy"] == policy and r["task"] == task
                     and r["condition"] == condition and "ood" in r),
                    None,
                )  # fmt: skip
                if row is None:
                    continue
                p = row["ood"]
                xs.append(t)
                ys.append(p["rate"])
                lo.append(p["rate"] - p["wilson95"][0])
                hi.append(p["wilson95"][1] - p["rate"])
            if xs:
                ax.bar(
                    [x + (k - len(conditions) / 2 + 0.5) * width for x in xs],
                    ys,
                    width,
                    yerr=[lo, hi],
                    capsize=2,
                    color=colours[k],
                    label=f"({condition}) {CONDITION_NAMES[condition]}",
                )
        ax.set_xticks(range(len(tasks)), tasks)
        ax.set_ylim(0, 1)
        ax.set_ylabel("success, out of distribution")
        ax.set_title(f"{policy} policy, {summary.get('reality', 'reference')} reality")
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


MULTI_CONDITIONS = ("a", "c")


def multi_task_cell(out: Path, s: Settings, condition: str, seed: int) -> dict[str, Any]:
    """DreMa's multi-task row, one cell: one heatmap policy trained on every task's data at
    once — (a) all the original demos, (c) all of them with all the imagined episodes — for
    ``steps × tasks`` steps (each task's share of the budget stays that of its own cells), then
    evaluated on every task as the single-task cells are. Stored keyed ``task = "multi"``."""
    runs = {t: _task(out, s, t) for t in s.tasks}
    data = FeatureCache.concat([r.training_set(condition, c) for r, c, _ in runs.values()])
    m0 = runs[s.tasks[0]][2]
    torch.manual_seed(seed)
    model = make_policy(
        "heatmap", len(m0["cameras"]), len(m0["joint_names"]) + 1, GRID,
        joint_state=s.joint_state, previous_keyframe=s.previous_keyframe,
    )  # fmt: skip
    start = time.time()
    steps = training_steps(s, len(data)) if s.epochs > 0 else s.steps * len(s.tasks)
    losses = fit(model, data, steps, s.batch_size, s.lr, seed, **fit_options(s))
    result: dict[str, Any] = {
        "samples": len(data),
        "steps": steps,
        "train_s": round(time.time() - start, 2),
        "final_loss": sum(losses[-10:]) / len(losses[-10:]),
        "tasks": {},
    }
    for t, (r, _, meta) in runs.items():
        policy_fn = ModelPolicy(model, meta)
        per: dict[str, Any] = {}
        for placement, n in (("ood", s.ood_episodes), ("id", s.id_episodes)):
            first = s.eval_seed + 1000 * seed
            t0 = time.time()
            outcome = r.reality.evaluate(
                policy_fn, t, n, first, placement, meta["max_keyframes"], s.image_size
            )
            per[placement] = {
                "successes": sum(o["success"] for o in outcome["outcomes"]),
                "episodes": n,
                "eval_s": round(time.time() - t0, 2),
            }
        result["tasks"][t] = per
    return result


# This process's task runs with their caches loaded: (out, task) → (run, caches, meta). A
# worker process keeps the tasks it has worked on, so its next cell of a task loads nothing.
_LOADED: dict[tuple[Path, str], tuple[TaskRun, dict[str, FeatureCache], dict[str, Any]]] = {}


def _task(out: Path, s: Settings, task: str) -> tuple[TaskRun, dict[str, FeatureCache], dict]:
    """The task's run, its feature caches and its meta (made when missing: the stages up to the
    caches), loaded once per process."""
    key = (out, task)
    if key not in _LOADED:
        t = TaskRun(out, task, s, CellStore(out / "stages", clean=False))
        _LOADED[key] = (t, t.caches(), t.meta())
    return _LOADED[key]


def prepare_task(out: Path, s: Settings, task: str, ceiling_only: bool = False) -> None:
    """The task's stages: the ceiling (when the settings ask for it), then everything its
    cells read — demos, worlds, imagined episodes, caches (all resumable)."""
    t = TaskRun(out, task, s, CellStore(out / "stages", clean=False))
    if s.ceiling:
        t.ceiling(t.max_keyframes())
    if not ceiling_only:
        _task(out, s, task)


def compute_cell(
    out: Path, s: Settings, task: str, condition: str, policy: str, seed: int
) -> dict[str, Any]:
    """One cell of a task: its condition's policy trained with the seed and evaluated."""
    t, caches, meta = _task(out, s, task)
    return t.cell(condition, policy, seed, caches, meta)


def _worker(threads: int) -> None:
    torch.set_num_threads(threads)


def summarise_multi(s: Settings, cells: CellStore) -> dict[str, Any]:
    """The multi-task cells pooled over seeds: per condition and task, OOD and ID successes
    with Wilson intervals, and the average over the tasks."""
    out: dict[str, Any] = {}
    for key, r in cells.cells():
        if key["task"] != "multi":
            continue
        row = out.setdefault(key["condition"], {"seeds": [], "tasks": {}, "samples": r["samples"]})
        row["seeds"].append(key["seed"])
        for t, per in r["tasks"].items():
            if t not in s.tasks:
                continue
            for placement, v in per.items():
                p = (
                    row["tasks"]
                    .setdefault(t, {})
                    .setdefault(placement, {"successes": 0, "episodes": 0})
                )
                p["successes"] += v["successes"]
                p["episodes"] += v["episodes"]
    for row in out.values():
        for per in row["tasks"].values():
            for p in per.values():
                p["rate"] = p["successes"] / p["episodes"]
                p["wilson95"] = list(wilson_interval(p["successes"], p["episodes"]))
        if set(row["tasks"]) == set(s.tasks):
            row["average"] = {
                pl: sum(per[pl]["rate"] for per in row["tasks"].values()) / len(row["tasks"])
                for pl in ("ood", "id")
            }
    return out


def run(
    s: Settings, out: Path, command: str, ceiling_only: bool = False, jobs: int = 1
) -> dict[str, Any]:
    """Runs (or resumes) the experiment under ``out``; returns the summary. With
    ``ceiling_only`` only the demos and the ceiling stage are made; ``jobs`` > 1 runs the
    stages and cells in that many worker processes."""
    torch.set_num_threads(s.threads)
    out.mkdir(parents=True, exist_ok=True)
    settings = out / "settings.json"
    # Tasks and threads may differ between invocations sharing a folder (tasks run in
    # parallel processes, then one invocation over all of them writes the report).
    fixed = {k: v for k, v in s.__dict__.items() if k not in ("tasks", "threads", "multi_task")}
    text = json.dumps(fixed, indent=1, sort_keys=True)
    # A folder written before a setting existed holds that setting's default.
    defaults = {f.name: f.default for f in fields(Settings) if f.default is not MISSING}
    stored = json.loads(settings.read_text()) if settings.is_file() else None
    if stored is not None and {**defaults, **stored} != {**defaults, **json.loads(text)}:
        raise SystemExit(
            f"{settings}: this folder holds an experiment with other settings; "
            "resume it with the same arguments or choose another --out"
        )
    settings.write_text(text)
    start = time.time()
    stages = CellStore(out / "stages")
    cells = CellStore(out / "cells")
    tasks: list[str] = []
    plan: list[tuple[str, str, str, int]] = []  # (task, condition, policy, seed); "multi" first
    if s.multi_task and len(s.tasks) > 1 and not ceiling_only:
        plan += [
            ("multi", condition, "heatmap", seed)
            for condition in MULTI_CONDITIONS
            for seed in range(s.seeds)
            if cells.get(task="multi", condition=condition, policy="heatmap", seed=seed) is None
        ]
    for task in s.tasks:
        todo = [
            (task, condition, policy, seed)
            for condition, policy, seed in cells_of(s, task)
            if cells.get(task=task, condition=condition, policy=policy, seed=seed) is None
        ]
        if todo or (ceiling_only and s.ceiling) or (plan and plan[0][0] == "multi"):
            tasks.append(task)
        else:
            log(f"{task}: every cell is done")
        if not ceiling_only:
            plan += todo

    def store(key: tuple[str, str, str, int], r: dict[str, Any]) -> None:
        task, condition, policy, seed = key
        cells.put(r, task=task, condition=condition, policy=policy, seed=seed)
        if task == "multi":
            log(
                f"multi-task ({condition}, seed {seed}): OOD "
                + ", ".join(f"{t} {v['ood']['successes']}/{v['ood']['episodes']}"
                            for t, v in r["tasks"].items())
            )  # fmt: skip
        else:
            log(
                f"{task}: ({condition}, {policy}, seed {seed}): OOD "
                f"{r['ood']['successes']}/{r['ood']['episodes']}, train {r['train_s']:.0f} s"
            )

    if jobs <= 1:
        # One process: each task's stages, then its cells, task by task; the multi-task cells
        # last (they read every task's data).
        multi = [k for k in plan if k[0] == "multi"]
        for task in tasks:
            prepare_task(out, s, task, ceiling_only)
            for key in [k for k in plan if k[0] == task]:
                log(f"{task}: cell ({key[1]}, {key[2]}, seed {key[3]}) …")
                store(key, compute_cell(out, s, *key))
            _LOADED.pop((out, task), None)
        for key in multi:
            log(f"multi-task: cell ({key[1]}, heatmap, seed {key[3]}) …")
            store(key, multi_task_cell(out, s, key[1], key[3]))
    else:
        # `jobs` worker processes of `threads` torch threads each: every task's stages side by
        # side, then every cell, the longest (multi-task) first; this process stores each
        # finished cell (the workers write stages and checkpoints only, each its own files).
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(jobs, context, _worker, (s.threads,)) as pool:
            for f in [pool.submit(prepare_task, out, s, t, ceiling_only) for t in tasks]:
                f.result()
            log(f"{len(plan)} cells on {jobs} worker processes …")
            running = {
                (
                    pool.submit(multi_task_cell, out, s, key[1], key[3])
                    if key[0] == "multi"
                    else pool.submit(compute_cell, out, s, *key)
                ): key
                for key in plan
            }
            for f in as_completed(running):
                store(running[f], f.result())
    wall = time.time() - start
    summary = summarise(out, s, cells, stages)
    summary["wall_s"] = wall
    (out / "results.json").write_text(json.dumps(summary, indent=1))
    (out / "report.md").write_text(report(summary, command, wall))
    bar_chart(summary, out / "success.png")
    log(f"wrote {out / 'report.md'}, {out / 'results.json'} and {out / 'success.png'}")
    return summary


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m drema.experiment", description=__doc__.splitlines()[0]
    )
    p.add_argument("--tasks", default="slide_block,place_cube,pick_cup,put_in_box",
                   help="comma-separated reference tasks (default: %(default)s)")  # fmt: skip
    p.add_argument(
        "--reality",
        default="reference",
        choices=REALITIES,
        help="where demos, scans and test episodes come from: drema's reference "
        "suite or PyBullet (pybullet_data's Panda, TinyRenderer; default: %(default)s)",
    )
    p.add_argument("--out", default="results", help="results folder (default: results/)")
    p.add_argument("--demos", type=int, default=1, help="demos per variation (default: 1)")
    p.add_argument("--seeds", type=int, default=2, help="training seeds per cell (default: 2)")
    p.add_argument("--steps", type=int, default=None, help="training steps per cell")
    p.add_argument(
        "--epochs",
        type=float,
        default=None,
        help="train max(steps, EPOCHS × samples / batch) steps per cell, at most "
        "--max-steps (default: a fixed --steps for every cell)",
    )
    p.add_argument("--max-steps", type=int, default=None, help="the cap of --epochs (4000)")
    p.add_argument(
        "--augment-yaw",
        type=float,
        default=None,
        help="heatmap policy, every condition: turn each drawn training sample by a yaw in "
        "±DEG about the grid centre (PerAct's augmentation; default: 0, none)",
    )
    p.add_argument(
        "--augment-shift",
        type=float,
        default=None,
        help="and shift it by up to ±M metres in x and y (default: 0)",
    )
    p.add_argument("--ood-episodes", type=int, default=None, help="OOD test episodes per seed")
    p.add_argument("--id-episodes", type=int, default=None, help="ID test episodes per seed")
    p.add_argument("--policies", default=None, help="comma-separated: heatmap,cnn")
    p.add_argument(
        "--no-joint-state",
        action="store_true",
        help="the heatmap policy reads only the gripper flag of the state, not the joint "
        "positions (PerAct's proprioception)",
    )
    p.add_argument(
        "--previous-keyframe",
        action="store_true",
        help="the heatmap policy also reads its previous keyframe (position and yaw: what a "
        "top-down scene does not show)",
    )
    p.add_argument(
        "--precision",
        default=None,
        choices=("float32", "bfloat16"),
        help="training precision: bfloat16 runs the forward pass under CPU autocast, ~1.5x "
        "faster a step (default: float32)",
    )
    p.add_argument(
        "--lr-schedule",
        default=None,
        choices=("constant", "cosine"),
        help="cosine: decay the learning rate to 0 over each cell's steps (default: constant)",
    )
    p.add_argument(
        "--conditions", default=None, help="comma-separated, of a,b,c,d (default: all four)"
    )
    p.add_argument("--ablation-tasks", default=None, help="tasks that get the ablation")
    p.add_argument("--threads", type=int, default=2, help="torch threads per process (default: 2)")
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="worker processes for the stages and cells (default: 1, this process); "
        "e.g. --jobs 2 --threads 1 on two cores",
    )
    p.add_argument(
        "--optimize",
        type=int,
        default=None,
        metavar="N",
        help="build every world with N iterations of the photometric optimisation "
        "(build --optimize; default: none)",
    )
    p.add_argument(
        "--bundled-robot",
        action="store_true",
        help="PyBullet reality: import its scans and demos without pybullet_data's URDF, so "
        "the world models use drema's bundled Panda (default: pybullet_data's own URDF)",
    )
    p.add_argument(
        "--multi-task",
        action="store_true",
        help="also train one heatmap policy on every task's data, (a) and (c)",
    )
    p.add_argument(
        "--no-ceiling",
        action="store_true",
        help="skip the ceiling stage (the scripted expert on the test scenes)",
    )
    p.add_argument(
        "--ceiling-only",
        action="store_true",
        help="record the demos and measure the ceiling only (no worlds, no cells)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="one task, one seed, a few episodes: the whole pipeline in CI minutes",
    )
    a = p.parse_args(argv)
    tasks = [t for t in a.tasks.split(",") if t]
    unknown = [t for t in tasks if t not in VARIATIONS]
    if unknown:
        p.error(f"unknown task {unknown[0]!r}; the tasks are {', '.join(VARIATIONS)}")
    s = quick_settings(tasks) if a.quick else Settings(tasks=tasks, seeds=a.seeds)
    s.reality = a.reality
    s.demos_per_variation = a.demos
    if a.steps is not None:
        s.steps = a.steps
    if a.epochs is not None:
        s.epochs = a.epochs
    if a.max_steps is not None:
        s.max_steps = a.max_steps
    if a.no_joint_state:
        s.joint_state = False
    if a.previous_keyframe:
        s.previous_keyframe = True
    if a.augment_yaw is not None:
        s.augment_yaw = a.augment_yaw
    if a.augment_shift is not None:
        s.augment_shift = a.augment_shift
    if a.optimize is not None:
        if a.optimize < 0:
            p.error("--optimize must be at least 0")
        s.optimize = a.optimize
    if a.bundled_robot:
        if a.reality != "pybullet":
            p.error("--bundled-robot is for --reality pybullet (the reference suite's robot is "
                    "the bundled Panda already)")  # fmt: skip
        s.bundled_robot = True
    if a.precision is not None:
        s.precision = a.precision
    if a.lr_schedule is not None:
        s.lr_schedule = a.lr_schedule
    if a.ood_episodes is not None:
        s.ood_episodes = a.ood_episodes
    if a.id_episodes is not None:
        s.id_episodes = a.id_episodes
    if a.policies:
        s.policies = a.policies.split(",")
    if a.conditions:
        s.conditions = [c for c in a.conditions.split(",") if c]
        if not s.conditions or any(c not in CONDITIONS for c in s.conditions):
            p.error(f"--conditions {a.conditions!r}: choose among {', '.join(CONDITIONS)}")
    s.threads = a.threads
    if a.ablation_tasks is not None:
        s.ablation_tasks = [t for t in a.ablation_tasks.split(",") if t]
    command = "python -m drema.experiment " + shlex.join(argv if argv is not None else sys.argv[1:])
    s.ceiling = not a.no_ceiling
    s.multi_task = a.multi_task
    if a.jobs < 1 or a.threads < 1:
        p.error("--jobs and --threads must be at least 1")
    summary = run(s, Path(a.out), command, ceiling_only=a.ceiling_only, jobs=a.jobs)
    for key, v in summary["averages"].items():
        ood, idd = (100 * v.get(k, float("nan")) for k in ("ood", "id"))
        print(f"{key}: OOD {ood:.1f} %, ID {idd:.1f} %")


if __name__ == "__main__":
    main()
