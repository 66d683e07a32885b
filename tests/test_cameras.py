"""Cameras as data (docs/cameras.md): a benchmark TOML's [camera] table, the camera options
of every rendering command, presets carried across robots (the paper's virtual 1.20 m camera
on the 0.18 m agent, checked by true depths), the camera recorded in demo manifests, run.json
and the leaderboard, files from before cameras were recorded read as their benchmark's camera
of that time, and a checkpoint refused (or run with a warning) under another camera than its
training camera."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from dm_control import mjcf

from rimbench.cli import main
from rimbench.errors import RimbenchError
from rimbench.resources import data_path
from rimbench.robots.embodiment import get_embodiment
from rimbench.sim.camera import CameraSpec, camera_preset
from rimbench.sim.render import Renderer
from rimbench.sim.world import World
from rimbench.tasks.benchmark import LEGACY_CAMERAS, get_benchmark, recorded_camera
from rimbench.tasks.leaderboard import _camera, leaderboard, load_summary
from rimbench.tasks.runs import check_out
from rimbench.training.demos import DemoSet, collect_demos
from tests.tasks.small_task import small_task

# objectnav-tiago's first, paper-recipe RIM: trained on demos that recorded no camera
PAPER_RECIPE_RIM = str(data_path("baselines", "checkpoints", "rim-cpu-small.safetensors"))

HABITAT_120 = "1.20 m 55x42 160x120 tilt -20"   # tiago-d435-tilt20 at the benchmarks' size


# ----------------------------------------------------------------------------- TOML

def write_benchmark(tmp_path: Path, camera: str, top_size: bool = True) -> Path:
    """A benchmark TOML on the Habitat agent whose camera part is `camera` (TOML text)."""
    size = "width = 160\nheight = 120\n" if top_size else ""
    camera_line = camera if camera.startswith("camera =") else ""
    table = "" if camera_line else f"[camera]\n{camera}\n"
    path = tmp_path / "cam.toml"
    path.write_text(f'name = "cam-test"\nrobot = "habitat_agent"\n{size}{camera_line}\n{table}'
                    f'[episodes]\nval = {{ per_house = 2 }}\n')
    return path


def test_a_camera_table_sets_any_field_over_a_preset(tmp_path):
    path = write_benchmark(tmp_path, 'preset = "tiago-d435"\ntilt_deg = -20\nnoise = "d435"\n'
                                     'depth_range = [0.5, 8]')
    bench = get_benchmark(str(path))
    spec = bench.camera()
    assert (spec.name, spec.robot, spec.height_m, spec.width, spec.height) == \
        ("tiago-d435", "habitat_agent", 1.2, 160, 120)
    assert (spec.tilt_deg, spec.noise, spec.depth_range) == (-20.0, "d435", (0.5, 8.0))
    assert spec.label() == f"{HABITAT_120} d435 depth 0.5-8 m"
    # options go over the table; a preset named instead replaces it (at the benchmark's size)
    assert bench.camera(tilt_deg=0).noise == "d435" and bench.camera(tilt_deg=0).tilt_deg == 0.0
    assert bench.camera(preset="habitat") == get_benchmark("objectnav-habitat").camera()
    # the size may sit in the table instead of at the top
    sized = write_benchmark(tmp_path, 'preset = "habitat"\nwidth = 64\nheight = 48', top_size=False)
    assert get_benchmark(str(sized)).camera().width == 64


@pytest.mark.parametrize("camera, message", [
    ("hfov_deg = 200", "[camera] hfov_deg=200.0 must be in 1..170 deg"),
    ('tilt_deg = "down"', "[camera] tilt_deg='down' must be a number"),
    ("depth_range = [6, 5]", "[camera] depth_range=(6.0, 5.0) needs 0 < min < max"),
    ("zoom = 2", "[camera]: unknown field(s) zoom; expected depth_range, height, height_m"),
    ('robot = "tiago_dual"', "[camera]: unknown field(s) robot"),
    ("width = 64", "width is given both at the top and in [camera]; give it once"),
    ('preset = "kinect"', "camera: unknown camera preset 'kinect'"),
    ("camera = 3", "camera = 3: a preset name or a [camera] table"),
])
def test_a_bad_camera_table_is_one_line_naming_file_and_field(tmp_path, camera, message):
    path = write_benchmark(tmp_path, camera)
    with pytest.raises(RimbenchError) as info:
        get_benchmark(str(path))
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- robots

def _floor_and_wall(wall_x: float | None):
    root = mjcf.RootElement(model="probe")
    root.worldbody.add("geom", name="floor", type="plane", size=[20, 20, 0.1])
    if wall_x is not None:   # a wall facing the camera, its front face at x = wall_x
        root.worldbody.add("geom", name="wall", type="box", pos=[wall_x + 0.05, 0, 1.5],
                           size=[0.05, 5.0, 1.5])
    return root


def _render(spec: CameraSpec, scene):
    world = World(spec, embodiment=spec.robot, scene=scene)
    renderer = Renderer(world.model, spec.width, spec.height)
    try:
        depth = renderer.render(world.data, world.camera_id, depth_range=spec.depth_range).depth
    finally:
        renderer.close()
    return world, depth


def test_the_habitat_agent_carries_a_tiago_preset_at_its_height_and_sees_true_depths():
    """The paper's virtual camera: tiago-d435 (1.20 m, 55 x 42 deg) on the 0.18 m agent."""
    bench = get_benchmark("objectnav-habitat")
    level = bench.camera(preset="tiago-d435", width=32, height=24)
    assert (level.robot, level.height_m) == ("habitat_agent", 1.2)
    # level: a wall 2.5 m ahead of the optical centre reads 2.5 m in every pixel (z-depth)
    probe = World(level, embodiment=level.robot)
    eye, _ = probe.camera_pose()
    assert eye[2] == pytest.approx(1.2, abs=1e-6)
    _, depth = _render(level, _floor_and_wall(eye[0] + 2.5))
    assert np.allclose(depth, 2.5, atol=0.01)
    # tilted 20 deg down: a floor pixel's depth is where its ray meets the floor from 1.20 m
    tilted = level.replace(tilt_deg=-20.0)
    _, depth = _render(tilted, _floor_and_wall(None))
    _, fy, _, cy = tilted.intrinsics
    for row in (12, 18, 23):
        below = (row + 0.5 - cy) / fy          # tan of the pixel's angle below the axis
        tilt = math.radians(20.0)
        expected = 1.2 / (math.sin(tilt) + below * math.cos(tilt))
        assert depth[row, 16] == pytest.approx(expected, abs=0.01), row
    assert depth[12, 16] > 3.3   # from the preset's 0.88 m it would read about 2.5 m


def test_tiago_takes_another_robots_preset_within_its_torso_range_only():
    bench = get_benchmark("objectnav-tiago")
    habitat = bench.camera(preset="habitat", width=32, height=24)
    assert (habitat.robot, habitat.height_m, habitat.hfov_deg) == ("tiago_dual", 0.88, 79.0)
    with pytest.raises(RimbenchError, match=r"camera height 0\.88 m is outside tiago_dual's "
                                            r"reachable range 1\.067\.\.1\.417 m") as info:
        World(habitat, embodiment=bench.embodiment)
    assert "\n" not in str(info.value)
    raised = habitat.replace(height_m=1.3)
    world = World(raised, embodiment=bench.embodiment)
    assert world.camera_pose()[0][2] == pytest.approx(1.3, abs=1e-6)
    # a preset's mount is the other robot's link: the carrier uses its own
    moved = get_embodiment("habitat_agent").carry_camera(
        camera_preset("tiago-d435").replace(mount="head_2_link", offset=(0.1, 0, 0)))
    assert (moved.mount, moved.offset) == (None, (0.0, 0.0, 0.0))


def test_robot_show_renders_a_preset_of_another_robot(tmp_path):
    out = tmp_path / "view.png"
    result = CliRunner().invoke(main, ["robot", "show", "habitat_agent", "--camera", "tiago-d435",
                                       "--width", "32", "--height", "24", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "habitat_agent camera 'tiago-d435' 32x24 at 1.200 m" in result.output


# ----------------------------------------------------------------------------- demos

DEMO_ARGS = ["--benchmark", "objectnav-habitat", "--split", "val", "--episodes", "1",
             "--per-house", "1", "--expert", "shortest"]
VIRTUAL = ["--camera", "tiago-d435", "--tilt", "-20", "--width", "40", "--height", "30"]


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory, encoder_file):
    """One shortest-path demo on the Habitat agent under the paper's virtual camera."""
    out = tmp_path_factory.mktemp("demos") / "virtual"
    result = CliRunner().invoke(main, ["demos", "collect", *DEMO_ARGS, "--encoder", encoder_file,
                                       *VIRTUAL, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_demos_record_their_camera_and_refeature_rerenders_under_another(demo_dir, encoder_file,
                                                                         tmp_path):
    camera = json.loads((demo_dir / "manifest.json").read_text())["config"]["camera"]
    expected = get_benchmark("objectnav-habitat").camera(preset="tiago-d435", tilt_deg=-20.0,
                                                         width=40, height=30)
    assert camera == expected.to_dict() and camera["robot"] == "habitat_agent"
    assert DemoSet(demo_dir).config.camera == camera
    # refeature under a level camera: each step's tilt keeps its offset from the camera's own
    out = tmp_path / "level"
    result = CliRunner().invoke(main, ["demos", "refeature", str(demo_dir), "--encoder",
                                       encoder_file, "--tilt", "0", "--out", str(out)])
    assert result.exit_code == 0, result.output
    level = DemoSet(out).config.camera
    assert level == {**camera, "tilt_deg": 0.0}
    with np.load(next((demo_dir / "shards").glob("*.npz"))) as a, \
            np.load(next((out / "shards").glob("*.npz"))) as b:
        assert np.allclose(b["tilt"], a["tilt"] + 20.0)
        assert not np.array_equal(a["rgb"], b["rgb"])           # other frames
        assert np.array_equal(a["action"], b["action"])         # the same trajectory
    # another camera into the same folder is refused
    again = CliRunner().invoke(main, ["demos", "refeature", str(demo_dir), "--encoder",
                                      encoder_file, "--tilt", "-10", "--out", str(out)])
    assert again.exit_code == 2 and "another source, encoder, camera or cell head" in again.output


@pytest.mark.parametrize("command", ["collect", "refeature"])
def test_a_bad_demo_camera_option_is_one_line_naming_it(command, demo_dir, tmp_path):
    out = tmp_path / "bad"
    head = (["demos", "collect", *DEMO_ARGS] if command == "collect"
            else ["demos", "refeature", str(demo_dir)])
    result = CliRunner().invoke(main, [*head, "--hfov", "200", "--out", str(out)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rimbench: error: --hfov: camera ")
    assert "hfov_deg=200.0 must be in 1..170 deg" in lines[0] and not out.exists()


def test_a_demo_folder_without_a_camera_reads_as_its_benchmarks_camera_then(demo_dir,
                                                                              encoder_file,
                                                                              tmp_path):
    old = tmp_path / "old"
    (old / "shards").mkdir(parents=True)
    for shard in (demo_dir / "shards").iterdir():
        (old / "shards" / shard.name).write_bytes(shard.read_bytes())
    manifest = json.loads((demo_dir / "manifest.json").read_text())
    del manifest["config"]["camera"]   # as written before cameras were recorded
    (old / "manifest.json").write_text(json.dumps(manifest))
    legacy = LEGACY_CAMERAS["objectnav-habitat"].to_dict()
    demos = DemoSet(old)
    assert demos.config.camera == legacy
    assert demos.manifest["config"]["camera"] == legacy   # what a checkpoint records
    # it resumes under the benchmark's camera (nothing to do), and refuses another
    args = dict(benchmark="objectnav-habitat", split="val", episodes=1, per_house=1,
                expert="shortest", encoder=encoder_file, progress=False)
    assert len(collect_demos(old, **args)) == 1
    with pytest.raises(RimbenchError, match="holds demos with another camera"):
        collect_demos(old, camera={"tilt_deg": -20.0}, **args)


# ----------------------------------------------------------------------------- runs

@pytest.fixture(scope="module")
def task(tmp_path_factory):
    root = tmp_path_factory.mktemp("camera-runs")
    bench, episodes = small_task(root, max_steps=3, per_house=1)
    return root, ["--benchmark", str(bench), "--episode-file", str(episodes), "--plots", "0"]


def _checkpoint(path: Path, demo_config: dict) -> str:
    """An untrained tiny GRU on the shipped encoder's features, with this demo config."""
    import torch

    from rimbench.policies.checkpoint import save_checkpoint
    from rimbench.policies.config import CONFIGS
    from rimbench.policies.registry import make_model

    config = dataclasses.replace(CONFIGS["tiny"], rgb_dim=256, depth_dim=128)
    torch.manual_seed(0)
    return str(save_checkpoint(path, make_model("gru", config), config,
                               {"demo_config": demo_config}))


def test_a_checkpoint_under_another_camera_is_refused_or_run_with_a_warning(task):
    root, args = task
    habitat = LEGACY_CAMERAS["objectnav-habitat"]
    ckpt = _checkpoint(root / "gru.safetensors", {"benchmark": "objectnav-habitat",
                                                  "encoder": "small-cnn",
                                                  "camera": habitat.to_dict()})
    out = root / "virtual"
    run = ["run", "--policy", "gru", "--checkpoint", ckpt, "--episodes", "1", *args,
           "--camera", "tiago-d435", "--out", str(out)]
    refused = CliRunner().invoke(main, run)
    assert refused.exit_code == 2
    line = refused.output.strip().splitlines()[-1]
    assert line == (f"rimbench: error: {ckpt} was trained with camera habitat (0.88 m 79x63.5 "
                    f"160x120) and is evaluated with camera tiago-d435 (1.20 m 55x42 160x120): "
                    f"hfov_deg, height_m, vfov_deg differ; evaluate it under its training "
                    f"camera, or pass --camera-mismatch warn to run it anyway")
    assert not (out / "run.json").exists()
    warned = CliRunner().invoke(main, [*run, "--camera-mismatch", "warn"])
    assert warned.exit_code == 0, warned.output
    assert "rimbench: warning: " in warned.output and "running anyway" in warned.output
    info = json.loads((out / "run.json").read_text())
    assert info["camera_mismatch"] == ["hfov_deg", "height_m", "vfov_deg"]
    assert info["training_camera"] == habitat.to_dict()
    assert info["camera"]["height_m"] == 1.2 and info["camera"]["robot"] == "habitat_agent"
    assert _camera(load_summary(out)) == "1.20 m 55x42 160x120 (trained on 0.88 m 79x63.5 160x120)"
    # under its own camera: no warning, the training camera recorded
    same = root / "same"
    ok = CliRunner().invoke(main, ["run", "--policy", "gru", "--checkpoint", ckpt, "--episodes",
                                   "1", *args, "--out", str(same)])
    assert ok.exit_code == 0 and "warning" not in ok.output
    info = json.loads((same / "run.json").read_text())
    assert "camera_mismatch" not in info and info["training_camera"] == info["camera"]


def test_checkpoints_without_a_recorded_camera_read_as_their_benchmarks_camera_then(tmp_path):
    from rimbench.policies.base import PolicyContext, make_policy

    context = PolicyContext.from_benchmark("objectnav-tiago", measure_camera=False)
    shipped = make_policy("rim", context, checkpoint=PAPER_RECIPE_RIM)
    assert shipped.training_camera == LEGACY_CAMERAS["objectnav-tiago"]
    assert shipped.training_camera.differences(get_benchmark("objectnav-tiago").camera()) == []
    assert shipped.training_camera.label() == HABITAT_120
    # a checkpoint trained on no demo folder has no training camera to check
    bare = _checkpoint(tmp_path / "bare.safetensors", {})
    assert make_policy("gru", context, checkpoint=bare).training_camera is None


def test_a_run_json_without_a_camera_resumes_under_the_benchmarks_camera(tmp_path):
    default = get_benchmark("objectnav-tiago").camera().to_dict()
    new = {"benchmark": "objectnav-tiago", "camera": default}
    (tmp_path / "run.json").write_text(json.dumps({"benchmark": "objectnav-tiago"}))
    assert check_out(tmp_path, new) == {"benchmark": "objectnav-tiago"}
    with pytest.raises(RimbenchError, match="holds results with another camera"):
        check_out(tmp_path, {**new, "camera": {**default, "tilt_deg": 0.0}})


ROOT = Path(__file__).resolve().parents[1]   # the checkout: studies/ is no installed data
# committed camera studies (studies/results/NAME with the study.json of studies/NAME.toml):
# their runs have their variants' cameras, checked below
STUDIES = sorted(p.parent for p in (ROOT / "studies" / "results").glob("*/study.json"))
SHIPPED = sorted(p.parent for folder in ("studies", "baselines")
                 for p in (ROOT / folder).rglob("run.json")
                 if not any(study in p.parents for study in STUDIES))


def test_shipped_results_keep_their_identity_and_camera_labels():
    """Every committed result: its recorded camera is what today's resolver makes of its
    benchmark's camera (so the folder still resumes), and the leaderboard reads it."""
    assert len(SHIPPED) > 10
    labels = {}
    for directory in SHIPPED:
        info = json.loads((directory / "run.json").read_text())
        today = get_benchmark(info["benchmark"]).camera().to_dict()
        assert info["camera"] == today, directory
        assert recorded_camera(info["camera"], info["benchmark"]).to_dict() == today
        labels[info["benchmark"]] = _camera(load_summary(directory))
    assert labels == {"objectnav-tiago": HABITAT_120, "objectnav-habitat": "0.88 m 79x63.5 160x120"}


@pytest.mark.parametrize("results", STUDIES, ids=lambda p: p.name)
def test_the_committed_camera_studies_ran_each_camera_they_name(results):
    """studies/results/NAME: every run under the camera the study resolved for its variant
    (today's resolver makes the same of the study file), the cross runs recording the
    training camera they differ from."""
    from rimbench.training.study import load_study

    study = load_study(ROOT / "studies" / f"{results.name}.toml")
    cameras = {v.name: v.spec.to_dict() for v in study.variants}
    resolved = json.loads((results / "study.json").read_text())["variants"]
    assert cameras == {v["name"]: v["camera_spec"] for v in resolved}
    runs = sorted(p.parent for p in results.rglob("run.json"))
    assert len(runs) == len(cameras) ** 2          # each variant's own run, then the cross runs
    for run in runs:
        info = json.loads((run / "run.json").read_text())
        evaluated = run.name.split("-on-")[-1]
        assert info["camera"] == cameras[evaluated], run
        assert recorded_camera(info["camera"], info["benchmark"]).to_dict() == info["camera"]
        if "-on-" in run.name:
            assert info["training_camera"] == cameras[run.name.split("-on-")[0]]
            assert info["camera_mismatch"], run


def test_shipped_baselines_rank_with_their_cameras(tmp_path):
    board = leaderboard([d for d in SHIPPED if d.parent.name == "objectnav-tiago"
                         and d.parent.parent.name == "results"
                         and d.parent.parent.parent.name == "baselines"], out=tmp_path)
    rows = [line for line in board.splitlines() if line.startswith("| ") and
            line.split("|")[1].strip().isdigit()]
    assert len(rows) == 9 and all(f"| {HABITAT_120} |" in row for row in rows)
