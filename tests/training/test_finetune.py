"""Few-shot fine-tuning (rimbench.training.finetune) and robot recordings
(rimbench.training.recordings), at tiny scale: a tiny encoder, three simulator demos, tiny
parent checkpoints, and synthetic recordings of a few steps."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rimbench.errors import RimbenchError
from rimbench.io import file_sha256
from rimbench.policies.checkpoint import read_checkpoint_meta
from rimbench.policies.encoders import load_encoder
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.actions import Action
from rimbench.training.demos import DemoSet
from rimbench.training.finetune import finetune
from rimbench.training.recordings import read_recording, recordings_to_demos, write_recording
from rimbench.training.trainer import train

BENCH = "objectnav-habitat"
H, W = 30, 40
CAMERA = CameraSpec(name="lab-cam", robot="habitat_agent", width=W, height=H, hfov_deg=70.0,
                    height_m=1.0, tilt_deg=0.0)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory, encoder_file):
    """A demo folder with every target (pose, segmentation, camera): four recordings, which
    convert in a second where a simulator collection takes half a minute."""
    root = tmp_path_factory.mktemp("ft-demos")
    _write_set(root / "rec", 4, seed=5, camera=CAMERA)
    recordings_to_demos(root / "rec", root / "demos", benchmark=BENCH, encoder=encoder_file,
                        progress=False)
    return root / "demos"


@pytest.fixture(scope="module")
def parents(demo_dir, tmp_path_factory):
    """Tiny parent checkpoints trained on `demo_dir`: a GRU with a goal detector and a RIM
    (every auxiliary head) that reads no pose."""
    root = tmp_path_factory.mktemp("ft-parents")
    gru = train("gru", demo_dir, root / "gru", config="tiny", progress=False, epochs=1,
                model_overrides={"goal_detector": True})
    rim = train("rim", demo_dir, root / "rim", config="tiny", progress=False, epochs=1,
                model_overrides={"agent_pose": False})
    return {"gru": gru, "rim": rim}


def _episode(rng, steps: int = 12, pose: bool = True, semantic: bool = True) -> dict:
    """A synthetic recording's arrays: forward, a turn, forward, stop."""
    actions = np.array([1] * (steps // 2) + [2] + [1] * (steps - steps // 2 - 2) + [0], np.int64)
    out = {"rgb": rng.integers(0, 256, (steps, H, W, 3), dtype=np.uint8),
           "depth": rng.uniform(0.3, 4.0, (steps, H, W)).astype(np.float32),
           "action": actions, "goal": "chair"}
    if pose:
        out["gps"] = np.cumsum(np.full((steps, 2), [0.25, 0.0], np.float32), axis=0) - 0.25
        out["compass"] = np.where(np.arange(steps) > steps // 2, np.radians(30), 0.0).astype(np.float32)
    if semantic:
        sem = np.full((steps, H, W), -1, np.int32)
        sem[-3:, 10:20, 15:30] = 0          # the goal (chair, index 0) fills the last frames
        out["semantic"] = sem
    return out


def _write_set(folder, n: int, seed: int = 0, camera=None, **kwargs) -> None:
    rng = np.random.default_rng(seed)
    for k in range(n):
        write_recording(folder / f"ep{k}.npz", **_episode(rng, **kwargs), camera=camera,
                        scene_id=f"lab-{k % 2}")


def _changed(a: dict, b: dict) -> set[str]:
    return {k for k in a if not torch.equal(a[k].float(), b[k].float())}


# ----------------------------------------------------------------------------- recordings

def test_a_written_recording_round_trips_into_a_demo_folder(tmp_path, encoder_file):
    rng = np.random.default_rng(1)
    arrays = _episode(rng)
    rec_dir = tmp_path / "rec"
    write_recording(rec_dir / "a.npz", **arrays, tilt=np.zeros(12), camera=CAMERA, episode_id="run-1")
    rec = read_recording(rec_dir / "a.npz")
    for key in ("rgb", "depth", "action", "gps", "compass", "semantic"):
        assert np.array_equal(getattr(rec, key), arrays[key]), key
    assert rec.goal == "chair" and rec.camera == CAMERA.to_dict() and rec.episode_id == "run-1"
    assert rec.success and not rec.collided.any()

    demos = recordings_to_demos(rec_dir, tmp_path / "demos", benchmark=BENCH, encoder=encoder_file,
                                progress=False)
    (ep,) = demos.episodes
    rgb, depth = load_encoder(encoder_file).encode(arrays["rgb"], arrays["depth"][..., None])
    assert np.array_equal(ep.rgb, rgb.astype(np.float16)) and np.array_equal(ep.depth, depth.astype(np.float16))
    assert np.array_equal(ep.label, arrays["action"]) and ep.meta["object_category"] == "chair"
    assert np.allclose(ep.gps, arrays["gps"]) and np.allclose(ep.compass, arrays["compass"])
    # the segmentation gives the semantic targets, the pose and camera the map target
    presence = demos.presence(ep, np.arange(len(ep)))
    assert presence[-1, 0] and not presence[0].any()
    assert demos.map_target(ep, np.arange(len(ep)))[:, 1].any()     # explored cells
    manifest = json.loads((tmp_path / "demos" / "manifest.json").read_text())
    assert manifest["recordings"]["available_targets"] == {"pose": True, "segmentation": True, "map": True}
    assert manifest["config"]["camera"] == CAMERA.to_dict()
    # a second conversion of the same recordings skips the encoded ones, also where the folder
    # was written before a demo-config key existed (here learner_rules); other recordings are refused
    del manifest["config"]["learner_rules"]
    (tmp_path / "demos" / "manifest.json").write_text(json.dumps(manifest))
    recordings_to_demos(rec_dir, tmp_path / "demos", benchmark=BENCH, encoder=encoder_file, progress=False)
    write_recording(rec_dir / "b.npz", **_episode(rng), camera=CAMERA)
    with pytest.raises(RimbenchError, match="other recordings"):
        recordings_to_demos(rec_dir, tmp_path / "demos", benchmark=BENCH, encoder=encoder_file,
                            progress=False)


def _bad(arrays: dict, key: str, value) -> dict:
    out = dict(arrays)
    if value is None:
        del out[key]
    else:
        out[key] = value
    return out


@pytest.mark.parametrize("key,value,match", [
    ("rgb", None, "missing"),
    ("rgb", np.zeros((12, H, W), np.uint8), "expected 4-d"),
    ("rgb", np.zeros((12, H, W, 3), np.float32), "dtype float32"),
    ("depth", np.ones((12, H, W + 1), np.float32), "frames of"),
    ("depth", -np.ones((12, H, W), np.float32), "negative"),
    ("action", np.full(11, 1), "11 steps"),
    ("action", np.full(12, 9), "expected 0..5"),
    ("goal", np.array("unicorn"), "unknown category 'unicorn'"),
    ("compass", None, "gps and compass go together"),
    ("semantic", np.full((12, H, W), 99, np.int32), "category indices"),
    ("colour", np.zeros(3), "unknown key"),
])
def test_a_bad_recording_is_a_one_line_error_naming_the_file_and_key(tmp_path, key, value, match):
    arrays = _bad({k: np.asarray(v) for k, v in _episode(np.random.default_rng(2)).items()}, key, value)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(RimbenchError, match=match) as err:
        read_recording(path, categories=("chair", "table"))
    message = str(err.value)
    assert "\n" not in message and str(path) in message and repr(key) in message


def test_a_file_that_is_no_recording_is_a_one_line_error(tmp_path):
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    with pytest.raises(RimbenchError, match=r"x\.npz: not a readable \.npz"):
        read_recording(tmp_path / "x.npz")
    with pytest.raises(RimbenchError, match="camera is 64x48 but the frames are 40x30"):
        write_recording(tmp_path / "y.npz", **_episode(np.random.default_rng(0)),
                        camera=CAMERA.replace(width=64, height=48))


# ----------------------------------------------------------------------------- fine-tuning

def test_finetuning_trains_the_policy_and_leaves_the_encoders_alone(parents, demo_dir, tmp_path,
                                                                   encoder_file):
    from rimbench.policies.learned import set_inference_defaults

    parent = tmp_path / "parent.safetensors"
    parent.write_bytes(parents["gru"].read_bytes())
    set_inference_defaults(parent, sample=True)
    parent_sha, encoder_sha = file_sha256(parent), file_sha256(encoder_file)
    out = finetune(parent, demo_dir, tmp_path / "ft", iterations=6, batch=2, lr=1e-2, warmup=1,
                   progress=False, freeze=("encoder.rgb", "encoder.depth"))
    before, after = load_file(str(parent)), load_file(str(out))
    changed = _changed(before, after)
    # the policy trained; the frozen projections of the features, and the frozen encoder
    # whose features the demos hold, are bit for bit the parent's
    assert {"gru.weight_ih_l0", "action_head.weight"} <= changed
    assert not {k for k in changed if k.startswith(("encoder.rgb.", "encoder.depth."))}
    assert file_sha256(encoder_file) == encoder_sha and file_sha256(parent) == parent_sha
    meta = read_checkpoint_meta(out)
    extra = meta["extra"]
    assert extra["finetune"]["parent_sha256"] == parent_sha
    assert extra["inference"] == {"sample": True}                    # the parent's rules kept
    assert extra["demo_config"]["encoder_fingerprint"] == load_encoder(encoder_file).fingerprint
    assert extra["iteration"] == 6
    info = json.loads((tmp_path / "ft" / "train.json").read_text())
    assert info["finetune"]["parent_sha256"] == parent_sha
    assert info["finetune"]["losses"]["detector"] is True           # demos with segmentation
    assert info["finetune"]["frozen"] == ["encoder.depth.0.bias", "encoder.depth.0.weight",
                                          "encoder.rgb.0.bias", "encoder.rgb.0.weight"]
    rows = list(csv.DictReader(open(tmp_path / "ft" / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == list(range(6)) and float(rows[0]["detector"]) > 0


def test_losses_without_their_targets_switch_off_and_training_runs(parents, tmp_path):
    rec_dir = tmp_path / "rec"
    _write_set(rec_dir, 3, pose=False, semantic=False)
    out = finetune(parents["rim"], rec_dir, tmp_path / "ft", iterations=3, batch=2, lr=1e-2,
                   warmup=1, progress=False)
    info = json.loads((tmp_path / "ft" / "train.json").read_text())
    ft = info["finetune"]
    assert ft["losses"] == {"action": True, "visual": False, "map": False, "semantic": False,
                            "detector": False}
    assert set(ft["losses_off"]) == {"visual", "map", "semantic", "detector"}
    assert "no pose" in ft["losses_off"]["visual"] and "no segmentation" in ft["losses_off"]["semantic"]
    rows = list(csv.DictReader(open(tmp_path / "ft" / "log.csv")))
    assert len(rows) == 3 and all(float(r[k]) == 0.0 for r in rows for k in ("visual", "map", "semantic"))
    assert all(float(r["action"]) > 0 for r in rows)
    changed = _changed(load_file(str(parents["rim"])), load_file(str(out)))
    assert "action_head.weight" in changed
    # the heads whose losses were off got no gradient: unchanged (AdamW skips them)
    assert not {k for k in changed if k.startswith(("vp_head.", "map_head.", "sem_head."))}
    # the recordings name no camera: the parent's is recorded (at their frame size), said so
    manifest = json.loads((tmp_path / "ft" / "demos" / "manifest.json").read_text())
    assert manifest["recordings"]["camera_assumed"] is True
    assert (manifest["config"]["camera"]["width"], manifest["config"]["camera"]["height"]) == (W, H)


def test_pose_present_turns_visual_prediction_on_and_a_pose_reading_model_needs_it(parents, demo_dir,
                                                                                 tmp_path):
    # pose, segmentation and camera: every loss of the RIM is on, and computed
    finetune(parents["rim"], demo_dir, tmp_path / "all", iterations=1, batch=2, progress=False)
    ft = json.loads((tmp_path / "all" / "train.json").read_text())["finetune"]
    assert ft["losses"] == {"action": True, "visual": True, "map": True, "semantic": True,
                            "detector": False} and ft["losses_off"] == {"detector": "the checkpoint has no such head"}
    (row,) = csv.DictReader(open(tmp_path / "all" / "log.csv"))
    assert all(float(row[k]) > 0 for k in ("visual", "map", "semantic"))
    rec_dir = tmp_path / "rec"
    _write_set(rec_dir, 2, pose=True, semantic=True)
    finetune(parents["rim"], rec_dir, tmp_path / "ft", iterations=2, batch=2, progress=False)
    ft = json.loads((tmp_path / "ft" / "train.json").read_text())["finetune"]
    # no camera recorded: the map target (depth projected at the pose) stays off
    assert ft["losses"] == {"action": True, "visual": True, "map": False, "semantic": True,
                            "detector": False}
    no_pose = tmp_path / "no-pose"
    _write_set(no_pose, 2, pose=False)
    with pytest.raises(RimbenchError, match=r"no pose .*\(agent_pose\)"):
        finetune(parents["gru"], no_pose, tmp_path / "ft2", iterations=1, batch=2, progress=False)


def test_resume_after_a_stop_ends_with_the_weights_of_an_uninterrupted_run(parents, demo_dir, tmp_path,
                                                                            monkeypatch):
    import rimbench.training.finetune as ft_module

    kwargs = dict(iterations=5, batch=2, lr=1e-2, warmup=1, save_every=2, progress=False)
    full = finetune(parents["gru"], demo_dir, tmp_path / "full", **kwargs)
    real, calls = ft_module.run_batch, []

    def stop_in_the_fourth_iteration(*args, **kw):   # after the save of iteration 2
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(ft_module, "run_batch", stop_in_the_fourth_iteration)
    with pytest.raises(KeyboardInterrupt):
        finetune(parents["gru"], demo_dir, tmp_path / "cut", **kwargs)
    monkeypatch.setattr(ft_module, "run_batch", real)
    assert read_checkpoint_meta(tmp_path / "cut" / "last.safetensors")["extra"]["iteration"] == 2
    with pytest.raises(RimbenchError, match="--resume"):
        finetune(parents["gru"], demo_dir, tmp_path / "cut", **kwargs)
    with pytest.raises(RimbenchError, match="train_config differs"):
        finetune(parents["gru"], demo_dir, tmp_path / "cut", resume=True, **dict(kwargs, lr=1e-3))
    cut = finetune(parents["gru"], demo_dir, tmp_path / "cut", resume=True, **kwargs)
    a, b = load_file(str(full)), load_file(str(cut))
    assert a.keys() == b.keys() and not _changed(a, b)
    rows = list(csv.DictReader(open(tmp_path / "cut" / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == [0, 1, 2, 3, 4]   # iteration 2's row redone once


def test_finetuning_refuses_demos_of_another_encoder(parents, demo_dir, tmp_path):
    from rimbench.policies.encoders import SmallCNNConfig, SmallCNNEncoder

    other = tmp_path / "other-encoder.safetensors"
    SmallCNNEncoder(SmallCNNConfig(rgb_channels=(8, 8, 16, 16, 16), depth_channels=(8, 8, 8, 16, 16),
                                   rgb_dim=16, depth_dim=16, input_size=(30, 40)), seed=9).save(other)
    rec_dir = tmp_path / "rec"
    _write_set(rec_dir, 2)
    demos = recordings_to_demos(rec_dir, tmp_path / "demos", benchmark=BENCH, encoder=str(other),
                                progress=False)
    with pytest.raises(RimbenchError, match="features of encoder .* refeature"):
        finetune(parents["gru"], demos, tmp_path / "ft", iterations=1, batch=2, progress=False)
    with pytest.raises(RimbenchError, match="freeze 'nothing' names no parameter"):
        finetune(parents["gru"], DemoSet(demo_dir), tmp_path / "ft", iterations=1,
                 progress=False, freeze=("nothing",))
