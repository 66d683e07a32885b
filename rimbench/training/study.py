"""Studies: `rimbench study STUDY.toml`, also `rimbench camera-study` (docs/camera-study.md).

A study file names a benchmark, a shared demo source, a policy recipe, an evaluation and a
list of variants (camera, robot through its benchmark, agent pose given or not, depth noise,
lidar guard; or the model: another policy, ModelConfig fields, the training seed, as in the
RIM paper's Tables 1-3). `run_study` takes every variant through five stages:

- demos:  the shared demonstrations re-rendered with the variant's camera at their recorded
          poses (`refeature_demos`: the RIM paper's protocol for Table 4, which replayed the
          same demonstrations with each camera on the unchanged robot). Where a variant's
          robot is not the source's (another footprint: the recorded paths may not be
          drivable), the `[demos.collect]` spec collects demos once per robot, and that
          robot's variants re-render those. A variant whose camera is the source's own uses
          the source as it is. A variant that names a `checkpoint` (a trained file, such
          as a shipped default) skips demos and train and is evaluated as it is.
- train:  behaviour cloning with the recipe (`train`), then the recipe's DAgger rounds, each
          a learner-driven collection under the variant's camera and a retraining on all
          of the variant's demos so far.
- eval:   the final checkpoint's float16 inference export (`inference.safetensors` in the
          training run's folder, the part of it the repository keeps) on the eval split
          under the variant's camera (`evaluate`).
- cross:  with `cross = true`, every checkpoint under every other variant's camera and
          benchmark (`evaluate(camera_mismatch="warn")`): the train-camera x eval-camera
          matrix, what a camera change costs without retraining.
- report: table.md / table.csv in Table 4's layout (SR, SPL, SoftSPL in percent with 95%
          house-cluster bootstrap CIs, as `rimbench compare` draws them, and the reference
          numbers the file gives), cross.md / cross.csv, plot.png and the leaderboard.

Every stage is resumable: a finished stage writes `stages/KEY.json` with the settings it
was made from and is skipped on a rerun with the same settings (refused, on one line, with
other settings); an unfinished one is re-entered, and the resume rules of demos, train and
run apply inside it.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable, file_sha256
from rimbench.policies.cells import cell_head_path, load_cell_detector
from rimbench.policies.checkpoint import read_checkpoint_meta
from rimbench.policies.config import ModelConfig
from rimbench.policies.learned import INFERENCE_DEFAULTS
from rimbench.policies.registry import model_kinds
from rimbench.resources import source_revision
from rimbench.sim.camera import CAMERA_PRESETS, CameraFieldError, CameraSpec
from rimbench.sim.views import metric_bar_chart, write_png
from rimbench.sim.world import World
from rimbench.tasks.benchmark import Benchmark, get_benchmark, recorded_camera
from rimbench.tasks.compare import paired_difference
from rimbench.tasks.evaluation import evaluate
from rimbench.tasks.leaderboard import leaderboard
from rimbench.tasks.results import EPISODES_FILE, read_episode_results, timestamp
from rimbench.training.demos import MANIFEST, collect_demos, refeature_demos
from rimbench.training.trainer import TRAIN_CONFIGS, export_checkpoint, train

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

STAGES = ("demos", "train", "eval", "cross", "report")
METRICS = (("success", "SR"), ("spl", "SPL"), ("soft_spl", "SoftSPL"))   # Table 4's columns
REFERENCE_KEYS = {"sr": "success", "spl": "spl", "soft_spl": "soft_spl"}

STUDY_KEYS = ("name", "description", "benchmark", "out", "cross", "demos", "recipe", "eval",
              "variants")
DEMOS_KEYS = ("source", "encoder", "seed", "cells", "cell_head", "collect")
COLLECT_DEFAULTS = {"split": "train", "episodes": 1900, "per_house": 10, "expert": "explore",
                    "perturb": 0.2, "face_goal": True, "inside_steps": 0, "seed": 0,
                    "encoder": "small-cnn"}
RECIPE_KEYS = ("policy", "config", "epochs", "batch", "seed", "threads", "blind",
               "goal_detector", "goal_swap", "model", "inference", "dagger")
INFERENCE_KEYS = ("sample", "stop_gate", "stop_area", "stop_near", "stop_threshold")
DAGGER_DEFAULTS = {"rounds": 0, "episodes": 400, "per_house": 10, "expert": "explore",
                   "expert_share": 0.0, "split": "train", "skip_houses": 0}
EVAL_DEFAULTS = {"split": "val", "episodes": None, "episode_file": None, "seed": 0, "plots": 0,
                 "cross_episodes": None}
VARIANT_KEYS = ("name", "benchmark", "robot", "camera", "agent_pose", "depth_noise",
                "lidar_guard", "policy", "model", "seed", "checkpoint", "reference")
TRAINING_KEYS = ("agent_pose", "model", "seed")   # what a variant with a checkpoint cannot set
CAMERA_KEYS = tuple(sorted({f.name for f in dataclasses.fields(CameraSpec)} - {"robot"}
                           | {"preset"}))
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")   # a folder name
_KINDS = {str: "a string", int: "an integer", float: "a number", bool: "true or false",
          dict: "a table", list: "a list"}


# ----------------------------------------------------------------------------- the file

@dataclass(frozen=True)
class Variant:
    """One row of the study: its camera (Benchmark.camera's keywords and the CameraSpec they
    resolve to on its benchmark), pose input, lidar guard, the model it trains where it is
    not the recipe's (policy, ModelConfig overrides, training seed) and reference numbers."""

    name: str
    benchmark: str                 # name or TOML path, as the study file gives it
    robot: str
    camera: dict                   # Benchmark.camera keywords: preset, width, height, fields
    spec: CameraSpec
    agent_pose: bool
    lidar_guard: float             # m; 0: off (or the robot has no lidar)
    has_lidar: bool
    reference: dict                # {"success"|"spl"|"soft_spl": percent, "source": text}
    policy: str | None = None      # None: the recipe's
    model: dict = dataclasses.field(default_factory=dict)   # over the recipe's model overrides
    seed: int | None = None        # training seed; None: the recipe's
    checkpoint: str | None = None  # a trained file evaluated as it is: no demos, no training

    def trains(self, recipe: dict) -> dict:
        """The recipe's policy, model overrides and seed with this variant's over them."""
        model = {**recipe["model"], **self.model, **({} if self.agent_pose else {"agent_pose": False})}
        return {"policy": self.policy or recipe["policy"], "model": model,
                "seed": recipe["seed"] if self.seed is None else self.seed}


@dataclass(frozen=True)
class Study:
    path: Path
    name: str
    description: str
    benchmark: str
    out: Path
    cross: bool
    demos: dict                    # source (path or None), encoder, seed, collect (dict or None)
    source_robot: str | None       # the robot the source demos were recorded on
    recipe: dict
    evaluation: dict
    variants: tuple[Variant, ...]

    def resolved(self) -> dict:
        """The study as study.json records it: every default filled in, cameras resolved."""
        return {"name": self.name, "description": self.description, "study_file": str(self.path),
                "benchmark": self.benchmark, "cross": self.cross, "demos": self.demos,
                "recipe": self.recipe, "eval": self.evaluation,
                "variants": [{**{k: v for k, v in dataclasses.asdict(variant).items()
                                 if k != "spec"}, "camera_spec": variant.spec.to_dict(),
                              "camera_label": variant.spec.label()}
                             for variant in self.variants]}


class _Checker:
    """One-line errors naming the study file and the key: `table4.toml: recipe.policy: ...`."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, problem: str):
        raise RimbenchError(f"{self.path}: {key}: {problem}")

    def table(self, value, key: str, allowed, required=()) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"{value!r} must be a table")
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            self.fail(key, f"unknown key(s) {', '.join(unknown)}; expected "
                      f"{', '.join(sorted(allowed))}")
        for name in required:
            if name not in value:
                self.fail(f"{key}.{name}" if key else name, "missing")
        return value

    def value(self, table: dict, name: str, where: str, kinds: tuple, default=None):
        """table[name] if it is one of `kinds` (an int is a float here), else `default`."""
        key = f"{where}.{name}" if where else name
        if name not in table:
            return default
        value = table[name]
        ok = isinstance(value, kinds) or float in kinds and isinstance(value, int)
        if not ok or isinstance(value, bool) and bool not in kinds:
            self.fail(key, f"{value!r} must be {' or '.join(_KINDS[k] for k in kinds)}")
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        return value

    def within(self, value, key: str, low: float, high: float, text: str):
        if value is not None and not low <= value <= high:
            self.fail(key, f"{value!r} must be {text}")
        return value


def load_study(path: str | Path) -> Study:
    """A study TOML, validated: every error is one line naming the file and the key."""
    path = Path(path)
    check = _Checker(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RimbenchError(f"{path}: study file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RimbenchError(f"{path}: unreadable study file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RimbenchError(f"{path}: malformed TOML: {exc}") from None
    check.table(raw, "", STUDY_KEYS, required=("name", "benchmark", "recipe", "variants"))
    name = check.value(raw, "name", "", (str,))
    if not NAME_PATTERN.match(name):
        check.fail("name", f"{name!r} must be a folder name (letters, digits, . _ -)")
    benchmark = check.value(raw, "benchmark", "", (str,))
    _benchmark(check, benchmark, "benchmark")
    demos, source_robot = _demos(check, raw.get("demos", {}), benchmark)
    recipe = _recipe(check, raw["recipe"])
    evaluation = _evaluation(check, raw.get("eval", {}))
    variants = _variants(check, raw["variants"], benchmark, demos, source_robot, recipe)
    out = Path(check.value(raw, "out", "", (str,), f"runs/camera-study/{name}"))
    return Study(path=path, name=name, description=check.value(raw, "description", "", (str,), ""),
                 benchmark=benchmark, out=out, cross=check.value(raw, "cross", "", (bool,), False),
                 demos=demos, source_robot=source_robot, recipe=recipe, evaluation=evaluation,
                 variants=variants)


def _cells_spec(demos: dict) -> dict:
    """The goal cells' part of a demos stage's spec (empty without cells, as before they existed)."""
    if not demos["cells"]:
        return {}
    return {"cells": True, **({"cell_head": demos["cell_head"]} if demos["cell_head"] else {})}


def _cells_argument(demos: dict) -> str | None:
    """collect/refeature_demos' `cells`: None (none), "" (the shipped head) or the head file."""
    return demos["cell_head"] if demos["cells"] else None


def _benchmark(check: _Checker, name: str, key: str) -> Benchmark:
    try:
        return get_benchmark(name)
    except RimbenchError as exc:
        check.fail(key, str(exc))


def _demos(check: _Checker, table, benchmark: str) -> tuple[dict, str | None]:
    """[demos]: the source folder (its robot read from its manifest), the collect spec, and
    whether the source is still to be collected (no finished folder there yet)."""
    check.table(table, "demos", DEMOS_KEYS)
    source = check.value(table, "source", "demos", (str,))
    collect = _collect(check, table["collect"]) if "collect" in table else None
    if source is None and collect is None:
        check.fail("demos", "give source = DEMO_FOLDER or a [demos.collect] table")
    robot, encoder, pending = None, collect["encoder"] if collect else "small-cnn", False
    if source is not None:
        manifest = Path(source) / MANIFEST
        try:
            record = json.loads(manifest.read_text()) if manifest.is_file() else {}
            config = record.get("config", {})
            finished = "stats" in record   # written when a collection or refeature completes
            if finished:
                robot = get_benchmark(config["benchmark"]).robot
                encoder = config.get("encoder") or "small-cnn"
        except (OSError, ValueError, KeyError, TypeError, AttributeError, RimbenchError) as exc:
            check.fail("demos.source", f"{manifest}: unreadable demo manifest ({exc})")
        if not finished and collect is None:
            check.fail("demos.source", f"{source}: no finished demo folder there; give a "
                       f"[demos.collect] table to collect it")
        if not finished:
            pending, robot = True, _benchmark(check, benchmark, "benchmark").robot
    # goal cells (policies.cells): every variant's demos re-rendered with them, from the
    # shipped cell head or the head file `cell_head`
    cells = check.value(table, "cells", "demos", (bool,), False)
    cell_head = check.value(table, "cell_head", "demos", (str,), "")
    if cell_head and not cells:
        check.fail("demos.cell_head", "needs cells = true")
    if cell_head and not cell_head_path(cell_head).is_file():
        check.fail("demos.cell_head", f"{cell_head}: file not found (make it with "
                   f"`rimbench encoders pretrain-cells`)")
    return {"source": source, "collect_source": pending, "collect": collect,
            "encoder": check.value(table, "encoder", "demos", (str,), encoder),
            "seed": check.value(table, "seed", "demos", (int,), 0),
            "cells": cells, "cell_head": cell_head}, robot


def _collect(check: _Checker, table) -> dict:
    """[demos.collect]: collect_demos' settings, defaults filled in."""
    check.table(table, "demos.collect", COLLECT_DEFAULTS)
    collect = {}
    for key, default in COLLECT_DEFAULTS.items():
        kinds = (float,) if isinstance(default, float) else (type(default),)
        collect[key] = check.value(table, key, "demos.collect", kinds, default)
    for key in ("episodes", "per_house"):
        check.within(collect[key], f"demos.collect.{key}", 1, math.inf, ">= 1")
    check.within(collect["perturb"], "demos.collect.perturb", 0.0, 0.999, "in [0, 1)")
    if collect["expert"] not in ("explore", "shortest"):
        check.fail("demos.collect.expert", f"{collect['expert']!r}: expected explore or shortest")
    return collect


def _recipe(check: _Checker, table) -> dict:
    """[recipe]: policy, training config and flags, inference rules, DAgger rounds."""
    check.table(table, "recipe", RECIPE_KEYS, required=("policy",))
    policy = check.value(table, "policy", "recipe", (str,))
    if policy not in model_kinds():
        check.fail("recipe.policy", f"{policy!r}: expected one of {', '.join(model_kinds())}")
    config = check.value(table, "config", "recipe", (str,), "cpu-small")
    if config not in TRAIN_CONFIGS:
        check.fail("recipe.config", f"{config!r}: expected one of {', '.join(TRAIN_CONFIGS)}")
    blind = check.value(table, "blind", "recipe", (str,), "keep")
    if blind not in ("keep", "mask", "drop"):
        check.fail("recipe.blind", f"{blind!r}: expected keep, mask or drop")
    model = _model_overrides(check, table.get("model", {}), "recipe.model")
    if check.value(table, "goal_detector", "recipe", (bool,), False):
        model["goal_detector"] = True
    recipe = {"policy": policy, "config": config, "blind": blind, "model": model,
              "epochs": check.value(table, "epochs", "recipe", (int,)),
              "batch": check.value(table, "batch", "recipe", (int,)),
              "seed": check.value(table, "seed", "recipe", (int,), 0),
              "threads": check.value(table, "threads", "recipe", (int,), 1),
              "goal_swap": check.value(table, "goal_swap", "recipe", (float,), 0.0)}
    for key in ("epochs", "batch", "threads"):
        check.within(recipe[key], f"recipe.{key}", 1, math.inf, ">= 1")
    check.within(recipe["goal_swap"], "recipe.goal_swap", 0.0, math.inf, ">= 0")
    rules = check.table(table.get("inference", {}), "recipe.inference", INFERENCE_KEYS)
    inference = {"sample": check.value(rules, "sample", "recipe.inference", (bool,), False)}
    for key in ("stop_gate", "stop_threshold"):
        inference[key] = check.within(check.value(rules, key, "recipe.inference", (float,), 0.0),
                                      f"recipe.inference.{key}", 0.0, 0.999, "in [0, 1)")
    if "stop_area" in rules:   # only when given: studies recorded before it stay resumable
        inference["stop_area"] = check.within(
            check.value(rules, "stop_area", "recipe.inference", (float,), 0.0),
            "recipe.inference.stop_area", 0.0, 0.999, "in [0, 1)")
    if "stop_near" in rules:   # metres; only when given, as stop_area
        inference["stop_near"] = check.within(
            check.value(rules, "stop_near", "recipe.inference", (float,), 0.0),
            "recipe.inference.stop_near", 0.0, math.inf, ">= 0")
    for key in ("stop_gate", "stop_area"):
        if inference.get(key, 0) > 0 and not model.get("goal_detector"):
            check.fail(f"recipe.inference.{key}", "needs goal_detector = true")
    recipe["inference"] = inference
    recipe["dagger"] = _dagger(check, table.get("dagger", {}))
    return recipe


def _model_overrides(check: _Checker, table, key: str) -> dict:
    """A [model] table: ModelConfig fields and values, but not agent_pose (a variant's key)."""
    model = dict(check.table(table, key, {f.name for f in dataclasses.fields(ModelConfig)}))
    if "agent_pose" in model:
        check.fail(f"{key}.agent_pose", "the pose input is per variant (agent_pose)")
    return model


def _dagger(check: _Checker, table) -> dict:
    check.table(table, "recipe.dagger", DAGGER_DEFAULTS)
    dagger = {}
    for key, default in DAGGER_DEFAULTS.items():
        kinds = (float,) if isinstance(default, float) else (type(default),)
        dagger[key] = check.value(table, key, "recipe.dagger", kinds, default)
    check.within(dagger["rounds"], "recipe.dagger.rounds", 0, 20, "in 0..20")
    check.within(dagger["episodes"], "recipe.dagger.episodes", 1, math.inf, ">= 1")
    check.within(dagger["per_house"], "recipe.dagger.per_house", 1, math.inf, ">= 1")
    check.within(dagger["expert_share"], "recipe.dagger.expert_share", 0.0, 1.0, "in [0, 1]")
    check.within(dagger["skip_houses"], "recipe.dagger.skip_houses", 0, math.inf, ">= 0")
    return dagger


def _evaluation(check: _Checker, table) -> dict:
    check.table(table, "eval", EVAL_DEFAULTS)
    evaluation = {"split": check.value(table, "split", "eval", (str,), "val"),
                  "episodes": check.within(check.value(table, "episodes", "eval", (int,)),
                                           "eval.episodes", 1, math.inf, ">= 1"),
                  "episode_file": check.value(table, "episode_file", "eval", (str,)),
                  "seed": check.value(table, "seed", "eval", (int,), 0),
                  "plots": check.within(check.value(table, "plots", "eval", (int,), 0),
                                        "eval.plots", 0, math.inf, ">= 0"),
                  # the cross matrix on the first N of them (its cells cost a full run each)
                  "cross_episodes": check.within(check.value(table, "cross_episodes", "eval", (int,)),
                                                 "eval.cross_episodes", 1, math.inf, ">= 1")}
    if evaluation["episode_file"] and not Path(evaluation["episode_file"]).is_file():
        check.fail("eval.episode_file", f"{evaluation['episode_file']}: file not found")
    return evaluation


def _variants(check: _Checker, entries, benchmark: str, demos: dict,
              source_robot: str | None, recipe: dict) -> tuple[Variant, ...]:
    if not isinstance(entries, list) or not entries:
        check.fail("variants", "a list of [[variants]] tables, at least one")
    variants, names = [], set()
    for i, entry in enumerate(entries):
        variant = _variant(check, entry, f"variants[{i}]", benchmark)
        if variant.name in names:
            check.fail(f"variants[{i}].name", f"{variant.name!r} is the name of an earlier variant")
        names.add(variant.name)
        if variant.robot != source_robot and demos["collect"] is None:
            check.fail(f"variants[{i}]", f"its robot {variant.robot} is not the demo source's "
                       f"({source_robot}): give a [demos.collect] table to collect demos for it")
        gates = [k for k in ("stop_gate", "stop_area") if recipe["inference"].get(k, 0) > 0]
        if variant.checkpoint:
            _check_checkpoint(check, variant, recipe, f"variants[{i}].checkpoint", gates)
        elif gates and not variant.trains(recipe)["model"].get("goal_detector"):
            check.fail(f"variants[{i}].model.goal_detector", f"recipe.inference.{gates[0]} needs it true")
        if (recipe["inference"].get("stop_near", 0) > 0 and not variant.checkpoint
                and not variant.trains(recipe)["model"].get("goal_cells")):
            check.fail(f"variants[{i}].model.goal_cells", "recipe.inference.stop_near needs it true")
        if variant.trains(recipe)["model"].get("goal_cells") and not demos["cells"] and not variant.checkpoint:
            check.fail(f"variants[{i}].model.goal_cells", "needs demos with goal cells: [demos] cells = true")
        variants.append(variant)
    return tuple(variants)


def _check_checkpoint(check: _Checker, variant: Variant, recipe: dict, where: str,
                      gates: list[str]) -> None:
    """A variant's trained file: a model of the variant's policy, with the goal detector the
    recipe's stop rules read."""
    try:
        meta = read_checkpoint_meta(variant.checkpoint)
    except RimbenchError as exc:
        check.fail(where, str(exc))
    policy = variant.trains(recipe)["policy"]
    if meta["kind"] != policy:
        check.fail(where, f"{variant.checkpoint} holds a {meta['kind']!r} model, the variant's "
                   f"policy is {policy!r}")
    if gates and not meta["config"].get("goal_detector"):
        check.fail(where, f"{variant.checkpoint} has no goal detector; recipe.inference.{gates[0]} needs one")


def _variant(check: _Checker, entry, where: str, study_benchmark: str) -> Variant:
    check.table(entry, where, VARIANT_KEYS, required=("name",))
    name = check.value(entry, "name", where, (str,))
    if not NAME_PATTERN.match(name):
        check.fail(f"{where}.name", f"{name!r} must be a folder name (letters, digits, . _ -)")
    benchmark = check.value(entry, "benchmark", where, (str,), study_benchmark)
    bench = _benchmark(check, benchmark, f"{where}.benchmark")
    robot = check.value(entry, "robot", where, (str,), bench.robot)
    if robot != bench.robot:
        check.fail(f"{where}.robot", f"{robot!r}: the robot is the benchmark's ({bench.robot} for "
                   f"{bench.name}); give benchmark = ... for another robot")
    noise = check.value(entry, "depth_noise", where, (bool,))
    camera, spec = _variant_camera(check, entry.get("camera", {}), f"{where}.camera", bench, noise)
    has_lidar = bench.embodiment.lidar is not None
    guard = check.value(entry, "lidar_guard", where, (bool, float), has_lidar)
    if guard is True:
        guard = INFERENCE_DEFAULTS["lidar_guard"]
    guard = float(check.within(guard or 0.0, f"{where}.lidar_guard", 0.0, 10.0, "in 0..10 m"))
    if guard > 0 and not has_lidar:
        check.fail(f"{where}.lidar_guard", f"robot {bench.robot} has no lidar")
    policy = check.value(entry, "policy", where, (str,))
    if policy is not None and policy not in model_kinds():
        check.fail(f"{where}.policy", f"{policy!r}: expected one of {', '.join(model_kinds())}")
    checkpoint = check.value(entry, "checkpoint", where, (str,))
    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            check.fail(f"{where}.checkpoint", f"{checkpoint}: file not found")
        for key in TRAINING_KEYS:
            if key in entry:
                check.fail(f"{where}.{key}", "a variant with a checkpoint is evaluated as it is, "
                           "not trained")
    return Variant(name=name, benchmark=benchmark, robot=bench.robot, camera=camera, spec=spec,
                   agent_pose=check.value(entry, "agent_pose", where, (bool,), True),
                   lidar_guard=guard, has_lidar=has_lidar,
                   reference=_reference(check, entry.get("reference", {}), f"{where}.reference"),
                   policy=policy, model=_model_overrides(check, entry.get("model", {}), f"{where}.model"),
                   seed=check.within(check.value(entry, "seed", where, (int,)), f"{where}.seed",
                                     0, math.inf, ">= 0"),
                   checkpoint=checkpoint)


def _variant_camera(check: _Checker, table, where: str, bench: Benchmark,
                    depth_noise: bool | None) -> tuple[dict, CameraSpec]:
    """The variant's [camera] table (CameraSpec fields over a preset, the benchmark's camera
    by default) as complete Benchmark.camera keywords, and the camera they resolve to; the
    same keywords re-render, collect and evaluate, so all three get this one camera."""
    fields = dict(check.table(table, where, CAMERA_KEYS))
    preset = fields.pop("preset", None)
    if preset is not None and preset not in CAMERA_PRESETS:
        check.fail(f"{where}.preset", f"unknown camera preset {preset!r}; expected one of "
                   f"{', '.join(CAMERA_PRESETS)}")
    keywords = {"preset": preset} if preset else {"preset": bench.camera_preset, **bench.camera_fields}
    keywords.update(width=bench.width, height=bench.height)
    keywords.update(fields)
    if depth_noise is not None:
        if "noise" in fields:
            check.fail(f"{where}.noise", "give depth_noise or camera.noise, not both")
        keywords["noise"] = "d435" if depth_noise else "none"
    try:
        spec = bench.camera(**keywords)
        World(spec, embodiment=bench.embodiment)   # a height or tilt the robot cannot reach
    except CameraFieldError as exc:
        check.fail(f"{where}.{exc.field}" if exc.field in fields else where, exc.problem)
    except RimbenchError as exc:
        check.fail(where, str(exc))
    return json.loads(json.dumps(keywords)), spec


def _reference(check: _Checker, table, where: str) -> dict:
    check.table(table, where, (*REFERENCE_KEYS, "source"))
    reference = {REFERENCE_KEYS[k]: check.within(check.value(table, k, where, (float,)),
                                                 f"{where}.{k}", 0.0, 100.0, "a percentage")
                 for k in REFERENCE_KEYS if k in table}
    if "source" in table:
        reference["source"] = check.value(table, "source", where, (str,))
    return reference


# ----------------------------------------------------------------------------- stages
INFERENCE_CHECKPOINT = "inference.safetensors"   # in each training run's folder


class _Stages:
    """stages/KEY.json: a finished stage, the settings it was made from and its outputs."""

    def __init__(self, out: Path):
        self.dir = out / "stages"

    def done(self, key: str, spec: dict, refuse: bool = True) -> dict | None:
        """The outputs of finished stage `key` made from `spec`; None when unfinished; a
        one-line error when it was made from other settings (None with refuse=False)."""
        path = self.dir / f"{key}.json"
        if not path.is_file():
            return None
        try:
            record = json.loads(path.read_text())
            old = record["spec"]
        except (OSError, ValueError, KeyError, TypeError):
            raise RimbenchError(f"{path}: unreadable stage record; delete it to redo the stage") from None
        spec = json.loads(json.dumps(spec))
        if old != spec and not refuse:
            return None
        if old != spec:
            differ = sorted(k for k in set(old) | set(spec) if old.get(k) != spec.get(k))
            raise RimbenchError(f"{path}: stage {key} was made with another {', '.join(differ)}; "
                                f"delete its outputs and this file to redo it, or pick another --out")
        return record.get("outputs", {})

    def finish(self, key: str, spec: dict, outputs: dict) -> dict:
        self.dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.dir / f"{key}.json", json.dumps(
            {"stage": key, "spec": spec, "outputs": outputs, "finished_at": timestamp(),
             "git_revision": source_revision()}, indent=1) + "\n")
        return outputs

    def alike(self, prefix: str, spec: dict) -> dict | None:
        """The outputs of a finished stage KEY starting with `prefix` made from `spec`
        (another variant's, which this one can share), else None."""
        spec = json.loads(json.dumps(spec))
        for path in sorted(self.dir.glob(f"{prefix}*.json")):
            try:
                record = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(record, dict) and record.get("spec") == spec:
                return record.get("outputs", {})
        return None

    def need(self, key: str, stage: str) -> dict:
        """The outputs of an earlier stage this one reads; an error naming it when missing."""
        path = self.dir / f"{key}.json"
        if not path.is_file():
            raise RimbenchError(f"{path.parent.parent}: stage {key} is not finished; run "
                                f"--stage {stage} first")
        return json.loads(path.read_text())["outputs"]


class _StudyRun:
    """The stages of one study in its out folder; `log` gets a line per stage done or skipped."""

    def __init__(self, study: Study, out: Path, workers: int, progress: bool, log,
                 selected: tuple[Variant, ...]):
        self.study, self.out, self.workers, self.progress, self.log = study, out, workers, progress, log
        self.stages = _Stages(out)
        self.selected = selected   # the variants whose demos, train, eval and cross run now

    def _stage(self, key: str, spec: dict, work, redo_on_change: bool = False) -> dict:
        """Skip a finished stage, else run work() -> outputs and record it finished; a stage
        finished from other settings is refused, or with `redo_on_change` redone."""
        done = self.stages.done(key, spec, refuse=not redo_on_change)
        if done is not None:
            self.log(f"{key}: done, skipped")
            return done
        outputs = self.stages.finish(key, spec, work())
        self.log(f"{key}: finished")
        return outputs

    # -- demos
    def demos(self) -> None:
        sources = {}
        for variant in self._trained():
            if variant.robot not in sources:
                sources[variant.robot] = self._source(variant)
            self._variant_demos(variant, sources[variant.robot])

    def _source(self, variant: Variant) -> str:
        """The shared demo folder of the variant's robot: the study's source (collected
        there first when it is not yet), or demos collected once for another robot, in
        demos/source-ROBOT, with [demos.collect] under its benchmark's own camera."""
        demos = self.study.demos
        if demos["source"] is not None and variant.robot == self.study.source_robot:
            if not demos["collect_source"]:
                return demos["source"]
            folder, benchmark = Path(demos["source"]), self.study.benchmark
        else:
            folder, benchmark = self.out / "demos" / f"source-{variant.robot}", variant.benchmark
        c = demos["collect"]

        def work():
            collect_demos(folder, benchmark=benchmark, split=c["split"], episodes=c["episodes"],
                          expert=c["expert"], workers=self.workers, per_house=c["per_house"],
                          encoder=c["encoder"], seed=c["seed"], perturb=c["perturb"],
                          face_goal=c["face_goal"], inside_steps=c["inside_steps"],
                          progress=self.progress, command=f"rimbench study {self.study.path}")
            return {"demos": str(folder)}

        spec = {"benchmark": benchmark, "collect": c, "folder": str(folder)}
        return self._stage(f"demos-source-{variant.robot}", spec, work)["demos"]

    def _cell_head(self):
        return load_cell_detector(self.study.demos["cell_head"] or None, self.study.demos["encoder"])

    def _variant_demos(self, variant: Variant, source: str) -> None:
        """The source re-rendered with the variant's camera (the source itself where its
        camera and encoder are the variant's already, an earlier variant's folder where
        that one was rendered alike)."""
        demos = self.study.demos
        config = json.loads((Path(source) / MANIFEST).read_text())["config"]
        # (a folder from before cameras were recorded: its benchmark's camera of that time)
        source_camera = recorded_camera(config.get("camera"), config.get("benchmark"))
        folder = self.out / "demos" / variant.name
        spec = {"source": source, "camera": variant.spec.to_dict(), "encoder": demos["encoder"],
                "seed": demos["seed"], **_cells_spec(demos)}
        same = (source_camera is not None and not source_camera.differences(variant.spec)
                and config.get("encoder") == demos["encoder"]
                and (not demos["cells"] or config.get("cell_head_fingerprint") == self._cell_head().fingerprint))

        def work():
            if same:
                return {"demos": source, "rerendered": False}
            shared = self.stages.alike("demos-", spec)
            if shared is not None:      # rendered alike for another variant already
                return shared
            made = refeature_demos(source, folder, encoder=demos["encoder"], workers=self.workers,
                                   seed=demos["seed"], camera=variant.camera, progress=self.progress,
                                   cells=_cells_argument(demos),
                                   command=f"rimbench study {self.study.path}")
            _check_camera(folder, CameraSpec.from_dict(made.config.camera), variant)
            return {"demos": str(folder), "rerendered": True}

        self._stage(f"demos-{variant.name}", spec, work)

    # -- train
    def _trained(self) -> list[Variant]:
        """The selected variants the study trains (not those that name a checkpoint)."""
        return [variant for variant in self.selected if not variant.checkpoint]

    def train(self) -> None:
        for variant in self.selected:
            if variant.checkpoint:
                self.log(f"train-{variant.name}: none, it evaluates {variant.checkpoint} as it is")
        for variant in self._trained():
            self._train_variant(variant)

    def _train_variant(self, variant: Variant) -> None:
        """Round 0 on the variant's demos, then each DAgger round: the last checkpoint drives
        a collection under the variant's camera, and a new run trains on every folder so far."""
        recipe, dagger = self.study.recipe, self.study.recipe["dagger"]
        folders = [self.stages.need(f"demos-{variant.name}", "demos")["demos"]]
        trains = variant.trains(recipe)
        checkpoint = None
        for round_ in range(dagger["rounds"] + 1):
            if round_ > 0:
                folders.append(self._dagger_round(variant, round_, checkpoint))
            run = self.out / "train" / variant.name / f"round-{round_}"
            spec = {"recipe": {**{k: v for k, v in recipe.items() if k not in ("inference", "dagger")},
                               "policy": trains["policy"], "seed": trains["seed"]},
                    "model": trains["model"], "demos": list(folders)}
            checkpoint = self._stage(f"train-{variant.name}-round-{round_}", spec,
                                     lambda: self._fit(run, folders, trains))["checkpoint"]

    def _fit(self, run: Path, folders: list[str], trains: dict) -> dict:
        recipe = self.study.recipe
        overrides = {k: recipe[k] for k in ("epochs", "batch") if recipe[k] is not None}
        best = train(trains["policy"], folders if len(folders) > 1 else folders[0], run,
                     config=recipe["config"], model_overrides=trains["model"], resume=True,
                     command=f"rimbench study {self.study.path}", progress=self.progress,
                     threads=recipe["threads"], seed=trains["seed"], blind=recipe["blind"],
                     goal_swap=recipe["goal_swap"], **overrides)
        # evaluated from the float16 inference export, as a shipped checkpoint is: it is what
        # the study folder keeps in the repository (about 1 MB), so a clone evaluates without
        # the demos; best/last (a cpu-small RIM's are 13 MB with its auxiliary heads) and the
        # optimiser state stay out of git (.gitignore)
        export = export_checkpoint(best, run / INFERENCE_CHECKPOINT)
        return {"checkpoint": str(export), "trained": str(best)}

    def _dagger_round(self, variant: Variant, round_: int, learner: str) -> str:
        """DAgger round `round_`: `learner` drives under the rules it is evaluated with (the
        recipe's inference rules, the variant's lidar guard), the expert labels; each round on
        houses after the previous round's."""
        d = self.study.recipe["dagger"]
        folder = self.out / "demos" / f"{variant.name}-dagger-{round_}"
        skip = d["skip_houses"] + (round_ - 1) * math.ceil(d["episodes"] / d["per_house"])
        rules = {**self.study.recipe["inference"], "lidar_guard": variant.lidar_guard}
        spec = {"learner_sha256": file_sha256(learner), "learner_rules": rules, "dagger": d, "skip_houses": skip,
                "camera": variant.spec.to_dict(), "encoder": self.study.demos["encoder"],
                **_cells_spec(self.study.demos)}

        def work():
            collect_demos(folder, benchmark=variant.benchmark, split=d["split"],
                          episodes=d["episodes"], expert=d["expert"], workers=self.workers,
                          per_house=d["per_house"], encoder=self.study.demos["encoder"],
                          learner=learner, learner_rules=rules, expert_share=d["expert_share"],
                          skip_houses=skip,
                          camera=variant.camera, progress=self.progress,
                          cells=_cells_argument(self.study.demos),   # as the first demos
                          command=f"rimbench study {self.study.path}")
            return {"demos": str(folder)}

        return self._stage(f"dagger-{variant.name}-{round_}", spec, work)["demos"]

    # -- eval and cross
    def eval(self) -> None:
        for variant in self.selected:
            self._evaluate(variant, variant, self.out / "eval" / variant.name, f"eval-{variant.name}")

    def cross(self) -> None:
        if not self.study.cross:
            self.log("cross: the study has cross = false; nothing to do")
            return
        for trained in self.selected:
            for on in self.study.variants:
                if on is not trained:
                    name = f"{trained.name}-on-{on.name}"
                    self._evaluate(trained, on, self.out / "cross" / name, f"cross-{name}")

    def _evaluate(self, trained: Variant, on: Variant, folder: Path, key: str) -> None:
        """`trained`'s checkpoint on `on`'s benchmark, camera and lidar guard (the recipe's
        inference rules); another camera than the training one runs with a warning, on the
        first `cross_episodes` episodes where the study gives that."""
        rounds = self.study.recipe["dagger"]["rounds"]
        checkpoint = trained.checkpoint or \
            self.stages.need(f"train-{trained.name}-round-{rounds}", "train")["checkpoint"]
        e = {k: v for k, v in self.study.evaluation.items() if k != "cross_episodes"}
        if on is not trained and self.study.evaluation["cross_episodes"]:
            e["episodes"] = self._cross_limit()
        kwargs = {"checkpoint": checkpoint, **self.study.recipe["inference"],
                  "lidar_guard": on.lidar_guard}
        spec = {"checkpoint_sha256": file_sha256(checkpoint), "benchmark": on.benchmark,
                "camera": on.spec.to_dict(), "eval": e, "policy_kwargs": kwargs}

        def work():
            evaluate(trained.trains(self.study.recipe)["policy"], benchmark=on.benchmark, split=e["split"],
                     episodes=e["episodes"], workers=self.workers, camera=on.camera, seed=e["seed"],
                     out=folder, episode_file=e["episode_file"], plots=e["plots"],
                     progress=self.progress, policy_kwargs=kwargs,
                     camera_mismatch="refuse" if on is trained else "warn",
                     policy_in_workers=True)   # on CPUs 2.5x the batched policy's steps/s
            return {"run": str(folder)}

        self._stage(key, spec, work)

    # -- report
    def report(self) -> None:
        """The tables, plot and leaderboard, redone when a run they read has changed; while
        another process still runs other variants (`variants=`), it waits for their evals."""
        missing = [v.name for v in self.study.variants
                   if not (self.stages.dir / f"eval-{v.name}.json").is_file()]
        if missing and len(self.selected) < len(self.study.variants):
            self.log(f"report: waits for the eval of {', '.join(missing)}")
            return
        runs = {v.name: self.stages.need(f"eval-{v.name}", "eval")["run"] for v in self.study.variants}
        inputs = list(runs.values())
        if self.study.cross:
            inputs += [self.stages.need(f"cross-{a.name}-on-{b.name}", "cross")["run"]
                       for a in self.study.variants for b in self.study.variants if a is not b]
        spec = {"runs": {run: file_sha256(Path(run) / EPISODES_FILE) for run in inputs},
                "study": self.study.resolved()}
        self._stage("report", spec, lambda: self._write_report(runs), redo_on_change=True)

    def _write_report(self, runs: dict) -> dict:
        rows = [_row(v, _run_records(runs[v.name]), self.study.recipe) for v in self.study.variants]
        atomic_write_text(self.out / "table.md", table_markdown(self.study, rows))
        atomic_write_text(self.out / "table.csv", table_csv(rows))
        cross = self._cross_cells(runs) if self.study.cross else None
        if cross is not None:
            atomic_write_text(self.out / "cross.md", cross_markdown(self.study, cross, self._cross_limit()))
            atomic_write_text(self.out / "cross.csv", cross_csv(self.study, cross))
        write_png(self.out / "plot.png", metric_bar_chart(
            f"camera study {self.study.name}: % (95% CI over houses; black: reference)",
            [(r["variant"], r["camera"], r["stats"], r["reference"]) for r in rows], METRICS))
        self._leaderboards(runs)
        return {"table": str(self.out / "table.md")}

    def _cross_limit(self) -> int | None:
        """The episodes of a cross cell: the split's first `cross_episodes` (None: all)."""
        e = self.study.evaluation
        limit = e["cross_episodes"]
        return min(limit, e["episodes"]) if limit and e["episodes"] else limit

    def _cross_cells(self, runs: dict) -> dict:
        """{(trained, on): {metric: value}}; the diagonal is the eval stage's runs, on the
        cells' episodes."""
        limit = self._cross_limit()
        cells = {}
        for trained in self.study.variants:
            for on in self.study.variants:
                name = f"{trained.name}-on-{on.name}"
                run = runs[on.name] if on is trained else \
                    self.stages.need(f"cross-{name}", "cross")["run"]
                records = [r for r in _run_records(run) if limit is None or r["episode_index"] < limit]
                cells[trained.name, on.name] = {k: 100 * float(np.mean([r[k] for r in records]))
                                                for k, _ in METRICS}
        return cells

    def _leaderboards(self, runs: dict) -> None:
        """One leaderboard per benchmark (runs on different episodes are not ranked together):
        in the study folder, or in leaderboard/BENCHMARK/ when the study has several."""
        groups: dict[str, list[str]] = {}
        for variant in self.study.variants:
            groups.setdefault(variant.benchmark, []).append(runs[variant.name])
        for benchmark, folders in groups.items():
            out = self.out if len(groups) == 1 else \
                self.out / "leaderboard" / Path(benchmark).stem
            leaderboard(folders, out=out)


def _check_camera(folder: Path, made: CameraSpec, variant: Variant) -> None:
    """The re-rendered folder records the variant's camera (one resolver: they must agree)."""
    differ = made.differences(variant.spec)
    if differ:
        raise RimbenchError(f"{folder}: demos re-rendered with camera {made.label()}, not the "
                            f"variant's {variant.spec.label()} ({', '.join(differ)} differ)")


def _run_records(run: str) -> list[dict]:
    records = read_episode_results(Path(run) / EPISODES_FILE)
    if not records:
        raise RimbenchError(f"{run}: no finished episodes")
    return records


def run_study(study: str | Path | Study, out: str | Path | None = None, stages=STAGES,
              workers: int = 1, progress: bool = True, log=print, variants=None) -> Path:
    """Run (or resume) the stages of a study, in order; -> the study folder.

    `out`: the study folder (default: the file's `out`, else runs/camera-study/NAME);
    `stages`: the stages to run now (each reads the finished outputs of the earlier ones);
    `workers`: processes for demo rendering and evaluation; `variants`: names of the
    variants to run now (default all), so that processes can share a study's variants."""
    study = study if isinstance(study, Study) else load_study(study)
    names = [v.name for v in study.variants]
    unknown = [n for n in variants or () if n not in names]
    if unknown:
        raise RimbenchError(f"{study.path}: no variant named {', '.join(unknown)}; it has "
                            f"{', '.join(names)}")
    selected = tuple(v for v in study.variants if not variants or v.name in variants)
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise RimbenchError(f"unknown stage(s) {', '.join(unknown)}; expected {', '.join(STAGES)}")
    if int(workers) != workers or workers < 1:
        raise RimbenchError(f"workers={workers!r} must be a positive integer")
    out = Path(out) if out is not None else study.out
    check_writable(out, what="study folder")
    out.mkdir(parents=True, exist_ok=True)
    runner = _StudyRun(study, out, int(workers), progress, log, selected)
    for stage in STAGES:
        if stage in stages:
            getattr(runner, stage)()
    # the study the folder's stages were made from (written once they ran, so that a study
    # refused by a stage of another leaves it as it was)
    resolved = json.dumps(study.resolved(), indent=1) + "\n"
    if not (out / "study.json").is_file() or (out / "study.json").read_text() != resolved:
        atomic_write_text(out / "study.json", resolved)
    return out


# ----------------------------------------------------------------------------- tables

def house_cluster_ci(records: list[dict], n_boot: int = 2000, seed: int = 0) -> dict:
    """{metric: {"mean", "ci_low", "ci_high"}} in percent for SR, SPL, SoftSPL: the 95% CI of
    a bootstrap over houses (episodes of one house are not independent), as
    `rimbench compare` draws it: the paired difference against an all-zero run is the mean."""
    run = {str(r["episode_id"]): r for r in records}
    zero = {e: {**r, **{k: 0.0 for k, _ in METRICS}} for e, r in run.items()}
    result = paired_difference([run], [zero], keys=[k for k, _ in METRICS], n_boot=n_boot,
                               seed=seed)
    return {k: {"mean": 100 * result[k]["diff"], "ci_low": 100 * result[k]["ci_low"],
                "ci_high": 100 * result[k]["ci_high"]} for k, _ in METRICS} | \
        {"episodes": result["episodes"], "houses": result["houses"]}


def _model_label(variant: Variant, recipe: dict) -> str:
    """'rim', 'rim map_h=1 map_w=1', 'gru seed 1': the variant's policy and what it changes."""
    trains = variant.trains(recipe)
    parts = [trains["policy"]] + [f"{k}={str(v).lower() if isinstance(v, bool) else v}"
                                  for k, v in sorted(variant.model.items())]
    if variant.seed is not None:
        parts.append(f"seed {variant.seed}")
    if variant.checkpoint:
        parts.append(Path(variant.checkpoint).name)
    return " ".join(parts)


def _row(variant: Variant, records: list[dict], recipe: dict) -> dict:
    spec = variant.spec
    guard = f"{variant.lidar_guard:g} m" if variant.lidar_guard else \
        ("off" if variant.has_lidar else "no lidar")
    return {"variant": variant.name, "robot": variant.robot, "benchmark": variant.benchmark,
            "height_m": spec.height_m, "hfov_deg": spec.hfov_deg, "vfov_deg": round(spec.vfov, 2),
            "width": spec.width, "height": spec.height, "tilt_deg": spec.tilt_deg,
            "noise": spec.noise, "agent_pose": variant.agent_pose, "lidar_guard": guard,
            "camera": spec.label(), "model": _model_label(variant, recipe),
            "changes_model": bool(variant.policy or variant.model or variant.seed is not None
                                  or variant.checkpoint),
            "reference": variant.reference, "records": records, "stats": house_cluster_ci(records)}


def _number(value: float) -> str:
    return f"{value:.1f}".rstrip("0").rstrip(".")


def _ci(stat: dict) -> str:
    return f"{stat['mean']:.2f} [{stat['ci_low']:.2f}, {stat['ci_high']:.2f}]"


def table_markdown(study: Study, rows: list[dict]) -> str:
    """table.md: Table 4's layout, a row per variant; paired differences from the first row."""
    has_reference = any(r["reference"] for r in rows)
    # a Model column where some variant trains another model than the recipe's
    has_model = any(r["changes_model"] for r in rows)
    head = ["Variant"] + ["Model"] * has_model + [
            "Robot", "Camera height", "FoV (H x V)", "Image", "Tilt", "Depth noise",
            "Agent pose", "Lidar guard", "Episodes", "SR", "SPL", "SoftSPL"]
    if has_reference:
        head += ["Reference SR / SPL / SoftSPL"]
    lines = [f"# Camera study {study.name}", "", study.description, "" if study.description else None,
             f"SR, SPL and SoftSPL in percent; 95% bootstrap CIs over houses in brackets "
             f"(`{study.evaluation['split']}` split, recipe `{study.recipe['policy']}` "
             f"`{study.recipe['config']}`).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * (9 + has_model) + "---:|" * 4
             + ("---|" if has_reference else "")]
    for r in rows:
        s = r["stats"]
        cells = [r["variant"]] + [r["model"]] * has_model + [r["robot"],
                 f"{r['height_m']:.2f} m" if r["height_m"] is not None else "mount",
                 f"{_number(r['hfov_deg'])}x{_number(r['vfov_deg'])}", f"{r['width']}x{r['height']}",
                 _number(r["tilt_deg"]), r["noise"], "given" if r["agent_pose"] else "discarded",
                 r["lidar_guard"], str(s["episodes"])] + [_ci(s[k]) for k, _ in METRICS]
        if has_reference:
            ref = r["reference"]
            cells.append(" / ".join(f"{ref[k]:.2f}" if k in ref else "-" for k, _ in METRICS)
                         + (f" ({ref['source']})" if ref.get("source") else ""))
        lines.append("| " + " | ".join(cells) + " |")
    lines += _differences(rows)
    return "\n".join(line for line in lines if line is not None) + "\n"


def _differences(rows: list[dict]) -> list[str]:
    """Each later row minus the first on the same episodes (same benchmark), paired, with a
    house-cluster bootstrap CI (`rimbench compare`)."""
    base = rows[0]
    others = [r for r in rows[1:] if r["benchmark"] == base["benchmark"]]
    if not others:
        return []
    lines = ["", f"Differences from `{base['variant']}` (percentage points, paired on the same "
             f"episodes, 95% CI over houses):", "", "| Variant | " +
             " | ".join(f"{label} diff" for _, label in METRICS) + " |", "|---|" + "---:|" * 3]
    first = {str(r["episode_id"]): r for r in base["records"]}
    for row in others:
        d = paired_difference([{str(r["episode_id"]): r for r in row["records"]}], [first],
                              keys=[k for k, _ in METRICS])
        lines.append(f"| {row['variant']} | " + " | ".join(
            f"{100 * d[k]['diff']:+.2f} [{100 * d[k]['ci_low']:+.2f}, {100 * d[k]['ci_high']:+.2f}]"
            for k, _ in METRICS) + " |")
    return lines


def table_csv(rows: list[dict]) -> str:
    fields = ["variant", "model", "robot", "benchmark", "height_m", "hfov_deg", "vfov_deg",
              "width", "height", "tilt_deg", "noise", "agent_pose", "lidar_guard", "camera"]
    header = fields + ["episodes", "houses"]
    for key, label in METRICS:
        header += [label.lower(), f"{label.lower()}_ci_low", f"{label.lower()}_ci_high"]
    header += [f"reference_{label.lower()}" for _, label in METRICS] + ["reference_source"]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for r in rows:
        s, ref = r["stats"], r["reference"]
        line = [r[f] for f in fields] + [s["episodes"], s["houses"]]
        for key, _ in METRICS:
            line += [round(s[key][x], 4) for x in ("mean", "ci_low", "ci_high")]
        line += [ref.get(key, "") for key, _ in METRICS] + [ref.get("source", "")]
        writer.writerow(line)
    return buffer.getvalue()


def cross_markdown(study: Study, cells: dict, cells_episodes: int | None = None) -> str:
    """cross.md: SR and SPL (percent) of each training camera (rows) under each evaluation
    camera (columns); the diagonal is the eval stage's run (its first `cells_episodes`)."""
    names = [v.name for v in study.variants]
    lines = [f"# Camera study {study.name}: train camera x eval camera", "",
             "Rows: the camera a checkpoint was trained with; columns: the camera it is "
             "evaluated with (off the diagonal under `--camera-mismatch warn`). Cells: SR / SPL "
             "in percent" + (f", on the first {cells_episodes} episodes." if cells_episodes else "."),
             "", "| trained \\ evaluated | " + " | ".join(names) + " |",
             "|---|" + "---:|" * len(names)]
    for trained in names:
        lines.append(f"| {trained} | " + " | ".join(
            f"{cells[trained, on]['success']:.2f} / {cells[trained, on]['spl']:.2f}"
            for on in names) + " |")
    lines += ["", "Cameras: " + "; ".join(f"`{v.name}` {v.spec.label()}" for v in study.variants)]
    return "\n".join(lines) + "\n"


def cross_csv(study: Study, cells: dict) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["trained", "evaluated", *(label.lower() for _, label in METRICS)])
    for trained in study.variants:
        for on in study.variants:
            cell = cells[trained.name, on.name]
            writer.writerow([trained.name, on.name, *(round(cell[k], 4) for k, _ in METRICS)])
    return buffer.getvalue()
