"""`rimbench run` end to end and the camera options: they reach the env's camera, and a bad
value is one line naming its option.

One house (seed 7) with two episodes, run with a copy of objectnav-habitat whose step budget
is 20, so a run takes a few seconds.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from rimbench.cli import main
from rimbench.policies.base import Policy
from rimbench.tasks.actions import Action
from tests.tasks.small_task import small_task

MAX_STEPS = 20


class CameraProbe(Policy):
    """Turns twice, then stops; keeps what it was told and shown (a class attribute: the CLI
    runs it in this process)."""

    seen: dict = {}

    def reset(self, index, objectgoal, seed=None):
        self.steps = 0

    def act(self, observations):
        type(self).seen = {"camera": self.context.camera, "rgb": observations["rgb"].shape[1:],
                           "depth_max": float(np.max(observations["depth"]))}
        self.steps += 1
        return np.array([Action.TURN_LEFT if self.steps < 3 else Action.STOP], np.int64)


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    bench, episodes = small_task(tmp_path_factory.mktemp("cli"), MAX_STEPS, per_house=2)
    return ["--benchmark", str(bench), "--episode-file", str(episodes), "--plots", "1"]


def test_run_writes_its_results_folder_and_prints_the_summary(task, tmp_path):
    out = tmp_path / "random"
    result = CliRunner().invoke(main, ["run", "--policy", "random", "--episodes", "1",
                                       "--out", str(out), *task])
    assert result.exit_code == 0, result.output
    for name in ("run.json", "episodes.jsonl", "summary.json", "summary.md"):
        assert (out / name).is_file(), name
    assert len(list((out / "trajectories").iterdir())) == 1
    run_info = json.loads((out / "run.json").read_text())
    assert run_info["benchmark"] == "objectnav-habitat" and run_info["policy"] == "random"
    assert run_info["benchmark_file"] == task[1] and run_info["task"]["max_steps"] == MAX_STEPS
    assert run_info["camera"] == {**run_info["camera"], "name": "habitat", "width": 160}
    overall = json.loads((out / "summary.json").read_text())["overall"]
    line = result.stdout.strip().splitlines()[-1]   # the progress bar is on stderr
    assert line.startswith(f"success {overall['success']['mean']:.3f} [")
    assert " spl " in line and " soft_spl " in line


def test_run_on_the_velocity_base_is_its_own_run(task, tmp_path):
    """`--base velocity` drives the physics base, is recorded as part of the run's task, and
    a teleported run cannot resume into its folder."""
    out = tmp_path / "velocity"
    runner = CliRunner()
    result = runner.invoke(main, ["run", "--policy", "tests.test_cli:CameraProbe", "--episodes",
                                  "1", "--base", "velocity", "--out", str(out), *task])
    assert result.exit_code == 0, result.output
    info = json.loads((out / "run.json").read_text())["task"]
    assert info["base"] == "velocity" and info["velocity_base"]["linear_speed"] == 0.2
    record = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert record["actions"][:2] == [Action.TURN_LEFT, Action.TURN_LEFT]
    assert record["path_length"] < 0.05   # turns in place: the base does not drift
    result = runner.invoke(main, ["run", "--policy", "tests.test_cli:CameraProbe", "--episodes",
                                  "1", "--out", str(out), *task])
    assert result.exit_code == 2 and "holds results with other task" in result.output


def test_camera_options_reach_the_env_camera(task, tmp_path):
    out = tmp_path / "probe"
    options = ["--camera", "habitat", "--width", "64", "--height", "48", "--hfov", "70",
               "--tilt", "-10", "--camera-height", "1.0", "--depth-max", "3.5",
               "--depth-noise", "d435"]
    result = CliRunner().invoke(main, ["run", "--policy", "tests.test_cli:CameraProbe",
                                       "--episodes", "1", "--out", str(out), *options, *task])
    assert result.exit_code == 0, result.output
    camera = CameraProbe.seen["camera"]
    assert (camera.name, camera.robot) == ("habitat", "habitat_agent")
    assert (camera.width, camera.height, camera.hfov_deg, camera.tilt_deg) == (64, 48, 70.0, -10.0)
    assert camera.height_m == 1.0 and camera.noise == "d435"
    assert camera.depth_range == (0.5, 3.5)   # the end not given stays the preset's
    assert CameraProbe.seen["rgb"] == (48, 64, 3) and CameraProbe.seen["depth_max"] <= 3.5
    recorded = json.loads((out / "run.json").read_text())["camera"]
    assert recorded["width"] == 64 and recorded["depth_range"] == [0.5, 3.5]


@pytest.mark.parametrize("options, message", [
    (["--hfov", "200"], "--hfov: camera habitat: hfov_deg=200.0 must be in 1..170 deg"),
    (["--width", "4"], "--width: camera habitat: width=4 must be an integer pixel count"),
    (["--tilt", "-95"], "--tilt: camera habitat: tilt_deg=-95.0 must be in -90..90 deg"),
    (["--camera-height", "7"], "--camera-height: camera habitat: height_m=7.0 must be in 0..5 m"),
    (["--depth-min", "6"], "--depth-min/--depth-max: camera habitat: depth_range=(6.0, 5.0)"),
    (["--camera", "kinect"], "unknown camera preset 'kinect'"),
    # another robot's preset is carried where the robot reaches its height, refused where not
    (["--camera", "habitat", "--benchmark", "objectnav-tiago"],
     "camera height 0.88 m is outside tiago_dual's reachable range 1.067..1.417 m"),
    (["--camera", "tiago-d435", "--camera-height", "1.6"],
     "camera height 1.6 m is outside habitat_agent's reachable range 0.200..1.500 m"),
])
def test_a_bad_camera_option_is_one_line_before_anything_is_written(tmp_path, options, message):
    out = tmp_path / "bad"
    result = CliRunner().invoke(main, ["run", "--policy", "random", "--benchmark",
                                       "objectnav-habitat", "--out", str(out), *options])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rimbench: error: ") and message in lines[0]
    assert not out.exists()


def test_train_offers_exactly_the_registered_model_kinds():
    """cli.py spells the kinds out (the registry import would slow every command's start):
    they must be the registry's."""
    from rimbench.policies.registry import model_kinds

    option = next(p for p in main.commands["train"].params if p.name == "policy")
    assert tuple(option.type.choices) == model_kinds()


def test_export_inference_rules_parse_or_fail_in_one_line():
    from rimbench.cli import parse_inference_rules
    from rimbench.errors import RimbenchError

    assert parse_inference_rules("sample, stop-gate=0.5") == {"sample": True, "stop_gate": 0.5}
    assert parse_inference_rules("sample=false,lidar_guard=0") == {"sample": False, "lidar_guard": 0.0}
    for bad, message in (("temperature=2", "unknown rule"), ("stop_gate=high", "needs a number"),
                         ("sample=3", "takes no value")):
        with pytest.raises(RimbenchError, match=message):
            parse_inference_rules(bad)
    with pytest.raises(RimbenchError, match="^--learner-inference 'x': unknown rule"):
        parse_inference_rules("x", "--learner-inference")
    result = CliRunner().invoke(main, ["train", "--policy", "gru", "--demos", "nowhere",
                                       "--export-inference", "sample"])
    assert result.exit_code != 0 and "--export-inference needs --export" in result.output


def test_finetune_options_refuse_what_would_change_the_model(tmp_path):
    """`train --finetune CKPT` takes the checkpoint's model: architecture options and the
    fine-tuning options without --finetune are refused in one line, before any work."""
    from pathlib import Path

    ckpt = str(Path(__file__).parents[1] / "baselines/checkpoints/objectnav-habitat/gru-cpu-small.safetensors")
    runner = CliRunner()
    result = runner.invoke(main, ["train", "--finetune", ckpt, "--demos", str(tmp_path),
                                  "--goal-film", "--map-size", "5"])
    assert result.exit_code != 0 and "drop --map-size, --goal-film" in result.output
    result = runner.invoke(main, ["train", "--policy", "gru", "--demos", str(tmp_path),
                                  "--iterations", "10"])
    assert result.exit_code != 0 and "go with --finetune" in result.output
    result = runner.invoke(main, ["train", "--finetune", ckpt, "--policy", "rim",
                                  "--demos", str(tmp_path)])
    assert result.exit_code != 0 and "holds a gru model" in result.output
    result = runner.invoke(main, ["train", "--demos", str(tmp_path)])
    assert result.exit_code != 0 and "--policy is required" in result.output
    result = runner.invoke(main, ["train", "--finetune", ckpt, "--demos", str(tmp_path),
                                  "--window", "200"])
    assert result.exit_code != 0 and "drop --window" in result.output
    result = runner.invoke(main, ["train", "--policy", "gru", "--demos", str(tmp_path),
                                  "--window", "0"])
    assert result.exit_code != 0 and "--window 0: steps per TBPTT window" in result.output


def test_train_window_and_epochs_reach_the_trainer(tmp_path, monkeypatch):
    """--window and --epochs override the training config the trainer is given."""
    import rimbench.training.trainer as trainer

    seen = {}

    def fake_train(policy, demos, out, **kwargs):
        seen.update(kwargs, policy=policy)
        return tmp_path / "best.safetensors"

    monkeypatch.setattr(trainer, "train", fake_train)
    result = CliRunner().invoke(main, ["train", "--policy", "gru", "--demos", str(tmp_path),
                                       "--out", str(tmp_path / "run"), "--window", "200",
                                       "--epochs", "18"])
    assert result.exit_code == 0, result.output
    assert (seen["policy"], seen["window"], seen["epochs"]) == ("gru", 200, 18)
