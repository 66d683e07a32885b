"""`rimbench camera-study`: a whole tiny study end to end.

Two shortest-path demos in one val house (the tiny encoder of conftest), two variants (the
source's own camera, and the paper's virtual 1.20 m camera tilted down at another image
size), the tiny GRU with the learned goal detector run sampled with the stop gate as the
shipped recipe is, two episodes of a 12-step copy of objectnav-habitat, and the cross matrix.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from safetensors import safe_open

from rimbench.cli import main
from rimbench.policies.checkpoint import read_checkpoint_meta
from rimbench.errors import RimbenchError
from rimbench.io import file_sha256
from rimbench.tasks.results import read_episode_results
from rimbench.training.demos import DemoSet, collect_demos
from rimbench.training.study import STAGES, load_study, run_study
from rimbench.training.study_commands import STAGES as COMMAND_STAGES, camera_study
from tests.tasks.small_task import small_task

VARIANTS = """
[[variants]]
name = "low"
agent_pose = false
camera = { preset = "habitat" }
reference = { sr = 47.43, spl = 13.90, soft_spl = 18.77, source = "paper" }

[[variants]]
name = "high"
agent_pose = false
camera = { preset = "tiago-d435", height_m = 1.20, tilt_deg = -20, width = 80, height = 60 }
"""


def study_text(bench: Path, episodes: Path, source: Path, encoder: str, epochs: int = 2,
               variants: str = VARIANTS) -> str:
    return f"""
name = "tiny"
benchmark = "{bench}"
cross = true

[demos]
source = "{source}"
encoder = "{encoder}"

[recipe]
policy = "gru"
config = "tiny"
epochs = {epochs}
goal_detector = true
blind = "mask"

[recipe.inference]
sample = true
stop_gate = 0.5

[eval]
episode_file = "{episodes}"
episodes = 2
cross_episodes = 1
""" + variants


@pytest.fixture(scope="module")
def study(tmp_path_factory, encoder_file):
    root = tmp_path_factory.mktemp("study")
    source = root / "demos"
    collect_demos(source, benchmark="objectnav-habitat", split="val", episodes=2, per_house=2,
                  expert="shortest", encoder=encoder_file, progress=False)
    # the demos' house (the val split's first), so that one house is built
    bench, episodes = small_task(root, max_steps=12, per_house=2, seed=0)
    path = root / "tiny.toml"
    path.write_text(study_text(bench, episodes, source, encoder_file))
    out = root / "out"
    lines = []
    run_study(path, out=out, progress=False, log=lines.append)
    return {"root": root, "path": path, "out": out, "source": source, "lines": lines,
            "bench": bench, "episodes": episodes, "encoder": encoder_file}


def _files(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


def test_each_variant_trains_on_frames_of_its_own_camera(study):
    out = study["out"]
    stages = {p.stem: json.loads(p.read_text())["outputs"] for p in (out / "stages").glob("*.json")}
    # the source's own camera: its demos as they are; the other camera: re-rendered
    assert stages["demos-low"] == {"demos": str(study["source"]), "rerendered": False}
    assert stages["demos-high"]["rerendered"] is True
    camera = json.loads((out / "demos" / "high" / "manifest.json").read_text())["config"]["camera"]
    assert (camera["height_m"], camera["tilt_deg"], camera["width"], camera["height"]) == \
        (1.2, -20.0, 80, 60)
    assert camera["hfov_deg"] == 55.0 and camera["vfov_deg"] == 42.0
    source, high = DemoSet(study["source"]), DemoSet(out / "demos" / "high")
    assert [len(e) for e in source.episodes] == [len(e) for e in high.episodes]
    assert not np.allclose(source.episodes[0].rgb.astype(np.float32),
                           high.episodes[0].rgb.astype(np.float32), atol=1e-3)
    # each checkpoint was trained on its variant's demos, pose input off, and evaluated under
    # its own camera
    for name, height in (("low", 0.88), ("high", 1.2)):
        info = json.loads((out / "train" / name / "round-0" / "train.json").read_text())
        assert info["model_config"]["agent_pose"] is False
        assert info["model_config"]["goal_detector"] is True
        run = json.loads((out / "eval" / name / "run.json").read_text())
        assert run["camera"]["height_m"] == height and "camera_mismatch" not in run
        assert run["training_camera"]["height_m"] == height
        assert run["policy_kwargs"]["stop_gate"] == 0.5 and run["policy_kwargs"]["sample"] is True


def test_the_table_has_a_row_per_variant_with_its_camera(study):
    out = study["out"]
    rows = list(csv.DictReader((out / "table.csv").open()))
    assert [r["variant"] for r in rows] == ["low", "high"]
    assert [(r["height_m"], r["tilt_deg"], r["width"], r["agent_pose"]) for r in rows] == \
        [("0.88", "0.0", "160", "False"), ("1.2", "-20.0", "80", "False")]
    assert rows[0]["reference_sr"] == "47.43" and rows[1]["reference_sr"] == ""
    for r in rows:
        assert r["episodes"] == "2" and r["houses"] == "1"
        assert float(r["sr_ci_low"]) <= float(r["sr"]) <= float(r["sr_ci_high"])
    table = (out / "table.md").read_text()
    assert "| low | habitat_agent | 0.88 m | 79x63.5 | 160x120 | 0 |" in table
    assert "| high | habitat_agent | 1.20 m | 55x42 | 80x60 | -20 |" in table
    assert "47.43 / 13.90 / 18.77 (paper)" in table and "Differences from `low`" in table
    # the cross matrix: every checkpoint under every camera, off the diagonal with a warning
    cells = list(csv.DictReader((out / "cross.csv").open()))
    assert {(c["trained"], c["evaluated"]) for c in cells} == \
        {("low", "low"), ("low", "high"), ("high", "low"), ("high", "high")}
    crossed = json.loads((out / "cross" / "low-on-high" / "run.json").read_text())
    assert crossed["camera"]["height_m"] == 1.2 and crossed["training_camera"]["height_m"] == 0.88
    assert "height_m" in crossed["camera_mismatch"]
    # the off-diagonal cells ran the first episode only (cross_episodes), and the diagonal
    # cells read the same episode of the eval runs
    assert len((out / "cross" / "low-on-high" / "episodes.jsonl").read_text().splitlines()) == 1
    assert "on the first 1 episodes" in (out / "cross.md").read_text()
    first = [r for r in read_episode_results(out / "eval" / "low" / "episodes.jsonl")
             if r["episode_index"] == 0][0]
    low = [c for c in cells if c["trained"] == c["evaluated"] == "low"][0]
    assert float(low["sr"]) == round(100 * first["success"], 4)
    board = (out / "leaderboard.md").read_text()
    assert "| low |" in board and "| high |" in board and "1.20 m 55x42 80x60 tilt -20" in board
    assert (out / "plot.png").stat().st_size > 1000


def test_a_rerun_skips_every_finished_stage(study):
    out = study["out"]
    before = _files(out)
    result = CliRunner().invoke(camera_study, [str(study["path"]), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert _files(out) == before                       # nothing rewritten
    assert "eval-high: done, skipped" in result.output and "report: done, skipped" in result.output
    # a finished stage made with other settings is refused, naming its record
    other = study["root"] / "other.toml"
    other.write_text(study_text(study["bench"], study["episodes"], study["source"],
                                study["encoder"], epochs=3))
    with pytest.raises(RimbenchError, match=r"train-low-round-0\.json: stage train-low-round-0 "
                                            r"was made with another recipe"):
        run_study(other, out=out, stages=("train",), progress=False, log=lambda line: None)
    assert _files(out) == before


def test_a_bad_study_file_is_one_line_naming_the_key(study, tmp_path):
    def error(variants: str = VARIANTS, **replace) -> str:
        text = study_text(study["bench"], study["episodes"], study["source"], study["encoder"],
                          variants=variants)
        for old, new in replace.items():
            text = text.replace(old, new)
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(RimbenchError) as exc:
            load_study(path)
        assert "\n" not in str(exc.value)
        return str(exc.value)

    assert error(VARIANTS.replace("tilt_deg = -20", "hfov_deg = 200")) == \
        f"{tmp_path / 'bad.toml'}: variants[1].camera.hfov_deg: hfov_deg=200.0 must be in 1..170 deg"
    assert ": variants[0].camera: unknown key(s) zoom" in error(
        VARIANTS.replace('preset = "habitat"', 'preset = "habitat", zoom = 2'))
    assert ": variants[1].camera.preset: unknown camera preset 'd436'" in error(
        VARIANTS.replace('"tiago-d435"', '"d436"'))
    assert ": variants[0].lidar_guard: robot habitat_agent has no lidar" in error(
        VARIANTS.replace('name = "low"', 'name = "low"\nlidar_guard = true'))
    assert ": variants[1].name: 'low' is the name of an earlier variant" in error(
        VARIANTS.replace('"high"', '"low"'))
    assert ": recipe.policy: 'lstm': expected one of" in error(**{'"gru"': '"lstm"'})
    assert ": recipe.inference.stop_gate: needs goal_detector = true" in error(
        **{"goal_detector = true": "goal_detector = false"})
    assert ": eval.episodes: 'two' must be an integer" in error(**{"episodes = 2": 'episodes = "two"'})
    # the command prints it on one line and exits 2
    bad = tmp_path / "bad.toml"
    result = CliRunner().invoke(camera_study, [str(bad)])
    assert result.exit_code == 2 and result.output.count("\n") == 1
    assert result.output.startswith(f"rimbench: error: {bad}: eval.episodes:")
    # a variant's model
    low = 'name = "low"'
    assert ": variants[0].policy: 'lstm': expected one of" in error(
        VARIANTS.replace(low, low + '\npolicy = "lstm"'))
    assert ": variants[0].model.agent_pose: the pose input is per variant" in error(
        VARIANTS.replace(low, low + "\nmodel = { agent_pose = true }"))
    assert ": variants[0].model.goal_detector: recipe.inference.stop_gate needs it true" in error(
        VARIANTS.replace(low, low + "\nmodel = { goal_detector = false }"))
    assert ": variants[0].seed: -1 must be >= 0" in error(VARIANTS.replace(low, low + "\nseed = -1"))
    assert ": recipe.inference.stop_area: 1.5 must be in [0, 1)" in error(
        **{"stop_gate = 0.5": "stop_gate = 0.5\nstop_area = 1.5"})
    assert ": recipe.inference.stop_area: needs goal_detector = true" in error(
        **{"goal_detector = true": "goal_detector = false", "stop_gate = 0.5": "stop_area = 0.03"})
    assert ": recipe.inference.stop_near: -1.0 must be >= 0" in error(
        **{"stop_gate = 0.5": "stop_gate = 0.5\nstop_near = -1.0"})
    assert ": variants[0].model.goal_cells: recipe.inference.stop_near needs it true" in error(
        **{"stop_gate = 0.5": "stop_gate = 0.5\nstop_near = 1.5"})
    assert ": variants[0].model.goal_cells: needs demos with goal cells: [demos] cells = true" in error(
        VARIANTS.replace(low, low + "\nmodel = { goal_cells = true }"))
    assert ": demos.cells: 'yes' must be true or false" in error(
        **{'encoder = "': 'cells = "yes"\nencoder = "'})
    assert ": demos.cell_head: needs cells = true" in error(
        **{'encoder = "': f'cell_head = "{study["encoder"]}"\nencoder = "'})
    assert f": demos.cell_head: {tmp_path}/no-head.safetensors: file not found" in error(
        **{'encoder = "': f'cells = true\ncell_head = "{tmp_path}/no-head.safetensors"\nencoder = "'})


def test_the_shipped_studies_load_with_the_papers_cameras():
    assert COMMAND_STAGES == STAGES
    assert main.commands["study"] is main.commands["camera-study"] is camera_study
    root = Path(__file__).resolve().parents[2] / "studies"
    table4 = load_study(root / "table4.toml")
    assert [v.spec.label() for v in table4.variants] == \
        ["0.88 m 79x63.5 160x120", "1.20 m 55x42 160x120", "1.20 m 55x42 160x120 tilt -20"]
    assert {v.robot for v in table4.variants} == {"habitat_agent"}
    assert not any(v.agent_pose for v in table4.variants)
    assert [v.reference["success"] for v in table4.variants] == [47.43, 40.36, 47.43]
    assert table4.recipe["inference"] == {"sample": True, "stop_gate": 0.5, "stop_threshold": 0.0}
    tiago = load_study(root / "tiago.toml")
    assert {(v.robot, v.spec.noise, v.lidar_guard) for v in tiago.variants} == \
        {("tiago_dual", "d435", 0.5)}
    assert [v.spec.label() for v in tiago.variants] == \
        ["1.20 m 55x42 160x120 d435", "1.20 m 55x42 160x120 tilt -20 d435"]


MODEL_VARIANTS = """
[[variants]]
name = "gru"

[[variants]]
name = "rim-1x1"
policy = "rim"
model = { map_h = 1, map_w = 1, aux_map = false }
seed = 1
reference = { sr = 45.74, spl = 14.94, soft_spl = 19.54, source = "RIM Table 2" }
"""


def test_model_variants_train_their_own_model_in_processes_of_their_own(study):
    # the paper's Tables 1-3 are variants of the model, not the camera; two processes
    # (`--variant`) can share a study's variants, and the report waits for both
    root = study["root"]
    path = root / "models.toml"
    path.write_text(study_text(study["bench"], study["episodes"], study["source"], study["encoder"],
                               variants=MODEL_VARIANTS).replace("cross = true", "cross = false"))
    out, lines = root / "models", []
    run_study(path, out=out, progress=False, log=lines.append, variants=("rim-1x1",))
    assert "report: waits for the eval of gru" in lines and not (out / "table.md").exists()
    assert not (out / "train" / "gru").exists()
    info = json.loads((out / "train" / "rim-1x1" / "round-0" / "train.json").read_text())
    assert info["policy"] == "rim" and info["train_config"]["seed"] == 1
    assert (info["model_config"]["map_h"], info["model_config"]["map_w"]) == (1, 1)
    assert info["model_config"]["aux_map"] is False and info["model_config"]["goal_detector"] is True
    # evaluated from the float16 inference export, which the repository keeps (not best/last)
    made = json.loads((out / "stages" / "train-rim-1x1-round-0.json").read_text())["outputs"]
    assert Path(made["checkpoint"]).name == "inference.safetensors"
    assert Path(made["trained"]).name == "best.safetensors" and Path(made["trained"]).is_file()
    with safe_open(made["checkpoint"], "pt") as f:
        assert {f.get_tensor(k).dtype for k in f.keys() if f.get_tensor(k).is_floating_point()} == {torch.float16}
        assert not any(k.startswith(("vp_head", "sem_head")) for k in f.keys())   # aux heads left out
    assert json.loads((out / "eval" / "rim-1x1" / "run.json").read_text())["policy_spec"] == "rim"
    result = CliRunner().invoke(camera_study, [str(path), "--out", str(out), "--variant", "gru"])
    assert result.exit_code == 0, result.output
    assert "train-rim-1x1-round-0: done" not in result.output   # not its variant: not touched
    gru = json.loads((out / "train" / "gru" / "round-0" / "train.json").read_text())
    assert gru["policy"] == "gru" and gru["train_config"]["seed"] == 0
    table = (out / "table.md").read_text()
    assert "| Variant | Model | Robot |" in table
    assert "| rim-1x1 | rim aux_map=false map_h=1 map_w=1 seed 1 | habitat_agent |" in table
    assert [r["model"] for r in csv.DictReader((out / "table.csv").open())] == \
        ["gru", "rim aux_map=false map_h=1 map_w=1 seed 1"]
    with pytest.raises(RimbenchError, match=r"models\.toml: no variant named rim-3x3; it has gru, rim-1x1"):
        run_study(path, out=out, variants=("rim-3x3",), progress=False, log=lambda line: None)


def test_a_variant_with_a_checkpoint_is_evaluated_as_it_is(study):
    # a trained file (a shipped default, say) as a row: no demos, no training, and the same
    # episodes, action for action, as the study's own evaluation of that file
    root, out = study["root"], study["out"]
    checkpoint = json.loads((out / "stages" / "train-low-round-0.json").read_text())["outputs"]["checkpoint"]
    variants = f"""
[[variants]]
name = "low-file"
policy = "gru"
checkpoint = "{checkpoint}"
camera = {{ preset = "habitat" }}
"""
    path = root / "file.toml"
    path.write_text(study_text(study["bench"], study["episodes"], study["source"], study["encoder"],
                               variants=variants).replace("cross = true", "cross = false"))
    lines, made = [], root / "file-out"
    run_study(path, out=made, progress=False, log=lines.append)
    assert f"train-low-file: none, it evaluates {checkpoint} as it is" in lines
    assert not (made / "demos").exists() and not (made / "train").exists()
    run = json.loads((made / "eval" / "low-file" / "run.json").read_text())
    assert run["weights"]["checkpoint_sha256"] == file_sha256(checkpoint)
    ours = read_episode_results(made / "eval" / "low-file" / "episodes.jsonl")
    theirs = read_episode_results(out / "eval" / "low" / "episodes.jsonl")
    assert len(ours) == 2 and {r["episode_id"]: r["actions"] for r in ours} == \
        {r["episode_id"]: r["actions"] for r in theirs}
    assert [r["model"] for r in csv.DictReader((made / "table.csv").open())] == \
        [f"gru {Path(checkpoint).name}"]
    # what only training sets is refused, on one line naming the key
    bad = root / "bad-file.toml"
    for extra, key in (("seed = 1", "seed"), ("model = { map_h = 1 }", "model")):
        bad.write_text(path.read_text().replace('name = "low-file"', f'name = "low-file"\n{extra}'))
        with pytest.raises(RimbenchError, match=rf"^{bad}: variants\[0\]\.{key}: a variant with a "
                                                r"checkpoint is evaluated as it is, not trained$"):
            load_study(bad)
    bad.write_text(path.read_text().replace('policy = "gru"\ncheckpoint', 'policy = "rim"\ncheckpoint'))
    with pytest.raises(RimbenchError, match=r"variants\[0\]\.checkpoint: .* holds a 'gru' model, "
                                            r"the variant's policy is 'rim'$"):
        load_study(bad)
    bad.write_text(path.read_text().replace(checkpoint, str(root / "missing.safetensors")))
    with pytest.raises(RimbenchError, match=r"variants\[0\]\.checkpoint: .*missing\.safetensors: file not found"):
        load_study(bad)


def test_the_shipped_model_studies_are_the_papers_tables():
    root = Path(__file__).resolve().parents[2] / "studies"
    tables = load_study(root / "rim-tables.toml")
    trains = {v.name: v.trains(tables.recipe) for v in tables.variants}
    assert {n: t["policy"] for n, t in trains.items() if t["policy"] != "rim"} == \
        {"gru": "gru", "episodic": "episodic"}
    assert (trains["rim-1x1"]["model"]["map_h"], trains["rim-5x5"]["model"]["map_w"]) == (1, 5)
    assert trains["rim-no-map-positions"]["model"]["map_positions"] is False
    assert trains["rim-no-agent-pose"]["model"]["agent_pose"] is False
    aux = {n: tuple(t["model"].get(f"aux_{a}", True) for a in ("visual", "map", "semantic"))
           for n, t in trains.items()}
    assert aux["rim"] == (True, True, True) and aux["rim-no-aux"] == (False, False, False)
    assert aux["rim-visual-semantic"] == (True, False, True) and aux["rim-map"] == (False, True, False)
    assert all(t["model"]["goal_detector"] for t in trains.values())
    assert tables.evaluation["split"] == "val" and tables.demos["collect"]["inside_steps"] == 2
    main = load_study(root / "main-comparison.toml")
    assert main.evaluation["split"] == "val-large"
    assert sorted((t["policy"], t["seed"]) for t in (v.trains(main.recipe) for v in main.variants)) == \
        sorted((p, s) for p in ("rim", "gru", "episodic") for s in (0, 1, 2))
    assert main.recipe == tables.recipe and main.demos == tables.demos
    assert main.recipe["inference"] == {"sample": True, "stop_gate": 0.5, "stop_area": 0.03,
                                        "stop_threshold": 0.0}
    # its seed-0 rows are the detector recipe's defaults, evaluated as they are (the GRU's and
    # RIM's moved when those defaults took goal cells)
    assert {v.name: v.checkpoint for v in main.variants if v.checkpoint} == \
        {"episodic-seed0": "baselines/checkpoints/objectnav-habitat/episodic-cpu-small.safetensors",
         **{f"{p}-seed0": f"studies/checkpoints/habitat-e18/{p}-e18-cpu-small.safetensors"
            for p in ("rim", "gru")}}
    for v in main.variants:
        if v.checkpoint:
            assert not read_checkpoint_meta(v.checkpoint)["config"].get("goal_cells")


def test_variants_rendered_alike_share_one_demo_folder(tmp_path):
    """A variant whose re-render settings equal another's finished one takes its folder
    (goal-cells variants differ in the model only), also from another process."""
    from rimbench.training.study import _Stages

    stages = _Stages(tmp_path)
    spec = {"source": "demos/x", "camera": {"width": 160}, "encoder": "small-cnn", "seed": 0, "cells": True}
    stages.finish("demos-a", spec, {"demos": "out/demos/a", "rerendered": True})
    assert stages.alike("demos-", dict(spec)) == {"demos": "out/demos/a", "rerendered": True}
    assert stages.alike("demos-", {**spec, "cells": False}) is None
    assert stages.alike("demos-", {**spec, "cell_head": "mid.safetensors"}) is None   # another head
    assert stages.alike("train-", spec) is None
