"""Frozen visual encoders (small CNN, CLIP RN50) and the small encoder's pretraining."""

import pickle
import struct
import warnings

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rimbench.errors import RimbenchError
from rimbench.policies import encoders as enc
from rimbench.policies.encoders import (CLIPResNet50Encoder, ModifiedResNet50, SmallCNNConfig,
                                        SmallCNNEncoder, load_encoder)
from rimbench.cli import encoders_pretrain
from rimbench.training.pretrain import collect_frames, presence_min_pixels, pretrain_small_encoder

SMALL_CAMERA = {"width": 80, "height": 60}


def _images(n, h=120, w=160, seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 5.0, (n, h, w, 1)).astype(np.float32)
    return rgb, depth


@pytest.fixture(scope="module")
def small():
    return SmallCNNEncoder(seed=3)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread: on a shared 2-core machine two threads spin-wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def _fresh_cache():
    enc.clear_cache()
    yield
    enc.clear_cache()


# ----------------------------------------------------------------------------- small CNN

def test_small_cnn_shapes_dtypes_and_size(small):
    rgb, depth = _images(5)
    f_rgb, f_depth = small.encode(rgb, depth)
    assert f_rgb.shape == (5, 256) and f_rgb.dtype == np.float32
    assert f_depth.shape == (5, 128) and f_depth.dtype == np.float32
    assert np.isfinite(f_rgb).all() and np.isfinite(f_depth).all()
    assert (small.name, small.rgb_dim, small.depth_dim) == ("small-cnn", 256, 128)
    assert len(small.fingerprint) == 16
    assert enc.count_parameters(small.net.rgb) < 1_000_000
    assert enc.count_parameters(small.net.depth) < 1_000_000
    assert not any(p.requires_grad for p in small.net.parameters())
    empty = small.encode(rgb[:0], depth[:0])
    assert empty[0].shape == (0, 256) and empty[1].shape == (0, 128)


def test_small_cnn_deterministic_and_batch_independent(small):
    rgb, depth = _images(9, seed=1)
    a = small.encode(rgb, depth)
    b = small.encode(rgb, depth)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    other = SmallCNNEncoder(seed=3)
    assert other.fingerprint == small.fingerprint
    assert SmallCNNEncoder(seed=4).fingerprint != small.fingerprint
    chunked = SmallCNNEncoder(seed=3)
    chunked.batch_size = 4
    c = chunked.encode(rgb, depth)
    np.testing.assert_allclose(c[0], a[0], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(c[1], a[1], rtol=1e-4, atol=1e-5)
    # depth matters, and is normalised by the far clip: far beyond it is the far clip
    far = small.encode(rgb[:2], np.full((2, 120, 160, 1), 5.0, np.float32))[1]
    farther = small.encode(rgb[:2], np.full((2, 120, 160, 1), 50.0, np.float32))[1]
    near = small.encode(rgb[:2], np.full((2, 120, 160, 1), 1.0, np.float32))[1]
    assert np.array_equal(far, farther) and not np.allclose(far, near)


@pytest.mark.parametrize("hw", [(60, 80), (480, 640), (97, 131)])
def test_small_cnn_any_resolution(small, hw):
    rgb, depth = _images(2, *hw)
    f_rgb, f_depth = small.encode(rgb, depth[..., 0])   # (N, H, W) depth works too
    assert f_rgb.shape == (2, 256) and f_depth.shape == (2, 128)


def test_encode_rejects_bad_inputs(small):
    rgb, depth = _images(2)
    with pytest.raises(RimbenchError, match="uint8"):
        small.encode(rgb.astype(np.float32), depth)
    with pytest.raises(RimbenchError, match="depth"):
        small.encode(rgb, depth.astype(np.int32))
    with pytest.raises(RimbenchError, match="frames"):
        small.encode(rgb, depth[:1])


def test_save_load_round_trip(small, tmp_path):
    e = SmallCNNEncoder(SmallCNNConfig(depth_range=(0.5, 4.0)), seed=1,
                        provenance={"command": "test", "frames": 3})
    path = e.save(tmp_path / "sub" / "enc.safetensors")
    loaded = SmallCNNEncoder.load(path)
    assert loaded.fingerprint == e.fingerprint
    assert loaded.config == e.config and loaded.provenance == {"command": "test", "frames": 3}
    rgb, depth = _images(3, 64, 64, seed=2)
    a, b = e.encode(rgb, depth), loaded.encode(rgb, depth)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    meta = enc.read_encoder_meta(path)
    assert meta["format"] == enc.FORMAT and meta["kind"] == "small-cnn"
    assert meta["config"]["input_size"] == [120, 160] and meta["config"]["depth_range"] == [0.5, 4.0]
    # by path, cached per spec in-process
    first = load_encoder(str(path))
    assert first is load_encoder(str(path)) and first.fingerprint == e.fingerprint
    assert load_encoder(first) is first
    on_cpu = load_encoder(str(path), device="cpu")
    assert on_cpu is first and np.array_equal(on_cpu.encode(rgb, depth)[0], a[0])


def test_bad_files_are_one_line_errors(small, tmp_path):
    good = small.save(tmp_path / "good.safetensors").read_bytes()
    cases = {
        "missing.safetensors": None,
        "truncated.safetensors": good[: len(good) // 2],
        "header-cut.safetensors": good[:40],
        "garbage.safetensors": b"\x00" * 100,
        "text.safetensors": b"hello, I am not an encoder at all",
        "flipped.safetensors": good[:-10] + bytes([good[-10] ^ 0x40]) + good[-9:],
    }
    for name, data in cases.items():
        path = tmp_path / name
        if data is not None:
            path.write_bytes(data)
        with pytest.raises(RimbenchError) as info:
            load_encoder(str(path))
        message = str(info.value)
        assert name in message and "\n" not in message, message


def test_wrong_kind_files_are_refused(tmp_path):
    from safetensors.torch import save as st_save

    from rimbench.policies.checkpoint import save_checkpoint
    from rimbench.policies.config import CONFIGS
    from rimbench.policies.registry import make_model

    policy = save_checkpoint(tmp_path / "policy.safetensors", make_model("gru", CONFIGS["tiny"]),
                             CONFIGS["tiny"])
    with pytest.raises(RimbenchError, match="policy checkpoint"):
        load_encoder(str(policy))
    plain = tmp_path / "plain.safetensors"
    plain.write_bytes(st_save({"x": torch.zeros(2)}))
    with pytest.raises(RimbenchError, match="not a rimbench encoder"):
        load_encoder(str(plain))
    other = tmp_path / "other.safetensors"
    other.write_bytes(st_save({"x": torch.zeros(2)}, metadata={
        enc.META_KEY: '{"format": "%s", "kind": "mystery"}' % enc.FORMAT}))
    with pytest.raises(RimbenchError, match="mystery"):
        SmallCNNEncoder.load(other)
    with pytest.raises(RimbenchError, match="unknown encoder"):
        load_encoder("no-such-encoder")
    with pytest.raises(RimbenchError, match="not found"):
        load_encoder(str(tmp_path / "no-such-file.pt"))


class _Evil:
    """Unpickling this creates the marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_loading_never_unpickles(tmp_path):
    marker = tmp_path / "pwned"
    for name in ("evil.safetensors", "evil.pt"):
        path = tmp_path / name
        path.write_bytes(pickle.dumps({"weight": _Evil(str(marker))}, protocol=2))
        with pytest.raises(RimbenchError):
            load_encoder(str(path))
        with pytest.raises(RimbenchError):
            load_encoder(f"clip-rn50:{path}")
        torch_pickle = tmp_path / f"torch-{name}"
        torch.save({"weight": _Evil(str(marker))}, torch_pickle)
        with pytest.raises(RimbenchError):
            load_encoder(f"clip-rn50:{torch_pickle}")
        with pytest.raises(RimbenchError):
            SmallCNNEncoder.load(torch_pickle)
    assert not marker.exists()


def test_missing_shipped_encoder_says_how_to_build_it(tmp_path, monkeypatch):
    monkeypatch.setattr(enc, "shipped_path", lambda: tmp_path / "small-cnn.safetensors")
    for spec in (None, "small-cnn"):
        with pytest.raises(RimbenchError, match="rimbench encoders pretrain"):
            load_encoder(spec)
    SmallCNNEncoder(seed=0).save(tmp_path / "small-cnn.safetensors")
    assert load_encoder().name == "small-cnn"


# ----------------------------------------------------------------------------- CLIP RN50

@pytest.fixture(scope="module")
def clip_files(tmp_path_factory):
    """A random RN50 image tower saved the way CLIP's state dict names it (fp16 convs, a
    `visual.` prefix, attention-pool and text-tower keys that must be ignored)."""
    from safetensors.torch import save_file

    root = tmp_path_factory.mktemp("clip")
    torch.manual_seed(0)
    net = ModifiedResNet50()
    for m in net.modules():   # non-trivial BN statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
    state = {}
    for k, v in net.state_dict().items():
        state[f"visual.{k}"] = v.half() if k.endswith("conv1.weight") else v.clone()
    state["visual.attnpool.positional_embedding"] = torch.randn(50, 2048)
    state["visual.attnpool.c_proj.weight"] = torch.randn(1024, 2048)
    state["token_embedding.weight"] = torch.randn(10, 8)
    pt = root / "rn50.pt"
    torch.save(state, pt)
    bad = dict(state)
    bad["visual.layer2.1.conv2.weight"] = torch.zeros(128, 128, 1, 1)
    bad_path = root / "bad.safetensors"
    save_file({k: v.contiguous() for k, v in bad.items()}, str(bad_path))
    missing = {k: v for k, v in state.items() if not k.startswith("visual.layer4.2.")}
    missing_path = root / "missing.safetensors"
    save_file({k: v.contiguous() for k, v in missing.items()}, str(missing_path))
    script = root / "scripted.pt"
    with warnings.catch_warnings():   # torch.jit is deprecated, OpenAI's files still use it
        warnings.simplefilter("ignore")
        torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(script))
    return {"pt": pt, "bad": bad_path, "missing": missing_path, "script": script,
            "state": {k[len("visual."):]: v.float() for k, v in state.items()
                      if k.startswith("visual.") and "attnpool" not in k}}


def test_clip_rn50_loads_clip_state_dict(clip_files, tmp_path):
    e = load_encoder(f"clip-rn50:{clip_files['pt']}")
    assert isinstance(e, CLIPResNet50Encoder)
    assert (e.rgb_dim, e.depth_dim) == (2048, 2048)
    own = e.rgb_net.state_dict()
    for k, v in clip_files["state"].items():
        if not k.endswith("num_batches_tracked"):
            assert torch.equal(own[k], v), k
    rgb, depth = _images(2, 60, 80)
    f_rgb, f_depth = e.encode(rgb, depth)
    assert f_rgb.shape == (2, 2048) and f_depth.shape == (2, 2048)
    assert f_rgb.dtype == np.float32 and np.isfinite(f_rgb).all() and np.isfinite(f_depth).all()
    again = CLIPResNet50Encoder(clip_files["pt"])   # the random depth tower is seeded
    assert again.fingerprint == e.fingerprint
    assert np.array_equal(again.encode(rgb, depth)[1], f_depth)
    # a small-CNN file's depth tower instead
    depth_file = SmallCNNEncoder(seed=5).save(tmp_path / "depth.safetensors")
    mixed = load_encoder(f"clip-rn50:{clip_files['pt']},depth={depth_file}")
    assert (mixed.rgb_dim, mixed.depth_dim) == (2048, 128)
    assert mixed.fingerprint != e.fingerprint


def test_clip_rn50_bad_weights(clip_files, tmp_path):
    with pytest.raises(RimbenchError, match=r"layer2\.1\.conv2\.weight.*\(128, 128, 3, 3\)"):
        load_encoder(f"clip-rn50:{clip_files['bad']}")
    with pytest.raises(RimbenchError, match="missing keys"):
        load_encoder(f"clip-rn50:{clip_files['missing']}")
    with pytest.raises(RimbenchError, match="TorchScript"):
        load_encoder(f"clip-rn50:{clip_files['script']}")
    with pytest.raises(RimbenchError, match="not found"):
        load_encoder(f"clip-rn50:{tmp_path / 'nope.pt'}")
    with pytest.raises(RimbenchError, match="weights file"):
        load_encoder("clip-rn50")


# ----------------------------------------------------------------------------- pretraining

@pytest.fixture(scope="module")
def frames():
    return collect_frames(seeds=[1000], frames_per_house=40, camera=SMALL_CAMERA, progress=False)


def test_collect_frames_matches_renderer(frames):
    from rimbench.robots.embodiment import get_embodiment
    from rimbench.scenes.house import load_house
    from rimbench.sim.render import Renderer
    from rimbench.sim.world import World
    from rimbench.tasks.benchmark import get_benchmark

    n, h, w = 40, SMALL_CAMERA["height"], SMALL_CAMERA["width"]
    assert frames.rgb.shape == (n, h, w, 3) and frames.rgb.dtype == np.uint8
    assert frames.depth.shape == (n, h, w, 1) and frames.depth.dtype == np.float16
    assert frames.presence.shape == (n, 21) and frames.presence.dtype == bool
    assert frames.area.shape == (n, 21) and frames.area.dtype == np.float32
    # presence is "enough pixels of the category", consistent with the area
    counts = np.round(frames.area * h * w)
    assert np.array_equal(frames.presence, counts >= presence_min_pixels(h, w))
    assert (frames.area >= 0).all() and (frames.area.sum(1) <= 1 + 1e-6).all()
    assert frames.presence.any(1).mean() > 0.3
    base = get_benchmark("objectnav-tiago").camera().tilt_deg
    tilts = np.round(frames.pose[:, 3]).astype(int)
    assert base in tilts and set(tilts) <= {base, base - 30, base + 30} and len(set(tilts)) > 1
    # re-render two frames at their poses: same pixels
    bench = get_benchmark("objectnav-tiago")
    spec = bench.camera(**SMALL_CAMERA)
    world = World(spec, embodiment=get_embodiment(bench.robot), scene=load_house(1000).mjcf_model())
    renderer = Renderer(world.model, w, h)
    for i in (0, 7):
        x, y, yaw, tilt = frames.pose[i]
        world.set_tilt_deg(tilt)
        world.set_base_pose(x, y, yaw)
        frame = renderer.render(world.data, world.camera_id, depth_range=spec.depth_range)
        assert np.array_equal(frame.rgb, frames.rgb[i])
        np.testing.assert_allclose(frames.depth[i, ..., 0].astype(np.float32), frame.depth,
                                   rtol=1e-3, atol=1e-3)
    renderer.close()
    with pytest.raises(RimbenchError, match="val split"):
        collect_frames(seeds=[0], frames_per_house=1, progress=False)


def test_near_frames_stand_within_a_metre_of_an_instance_and_face_it():
    """near_prob=1: every frame stands in a labelled object's view region looking at it, and
    `near` marks exactly the visible categories with an instance footprint within 1 m."""
    import math

    from rimbench.robots.embodiment import get_embodiment
    from rimbench.scenes.house import VIEW_RADIUS, _distance_to_polygon, load_house
    from rimbench.tasks.benchmark import get_benchmark

    frames = collect_frames(seeds=[1000], frames_per_house=30, camera=SMALL_CAMERA,
                            progress=False, near_prob=1.0)
    bench = get_benchmark("objectnav-tiago")
    embodiment = get_embodiment(bench.robot)
    house = load_house(1000)
    nav = house.navmesh(embodiment.radius, embodiment.height)
    cats = list(frames.categories)
    labelled = [o for o in house.objects if o.category in cats]
    slack = nav.resolution * math.sqrt(2)     # the region is cell centres within 1 m
    facing = 0
    for k in range(len(frames)):
        xy = frames.pose[k, :2]
        assert nav.is_navigable(xy)
        dist = {o.instance_id: float(_distance_to_polygon(xy[None], np.asarray(o.footprint))[0])
                for o in labelled}
        close = {o.category for o in labelled if dist[o.instance_id] <= VIEW_RADIUS - slack}
        far = {o.category for o in labelled} - {o.category for o in labelled
                                                if dist[o.instance_id] <= VIEW_RADIUS + slack}
        assert min(dist.values()) <= VIEW_RADIUS + slack, f"frame {k}: no object within 1 m"
        for c, name in enumerate(cats):
            if frames.near[k, c]:
                assert frames.presence[k, c] and name not in far
            elif name in close:
                assert not frames.presence[k, c]
        # the yaw points at some close object's footprint centre within the 45 deg jitter
        yaw = frames.pose[k, 2]
        for o in labelled:
            if dist[o.instance_id] <= VIEW_RADIUS + slack:
                cx, cy = np.asarray(o.footprint).mean(axis=0)
                off = math.atan2(cy - xy[1], cx - xy[0]) - yaw
                if abs(math.atan2(math.sin(off), math.cos(off))) <= math.pi / 4 + 1e-6:
                    facing += 1
                    break
    assert facing == len(frames)
    assert frames.near.any(1).mean() > 0.5       # facing an object usually sees it
    assert frames.info["near_prob"] == 1.0
    with pytest.raises(RimbenchError, match="near_prob"):
        collect_frames(seeds=[1000], frames_per_house=1, progress=False, near_prob=1.5)


def test_pretrain_tiny_run_learns_and_writes_loadable_file(tmp_path):
    lines = []
    path = pretrain_small_encoder(tmp_path / "enc.safetensors", houses=1, frames=48, epochs=2,
                                  batch=16, lr=3e-3, progress=False, camera=SMALL_CAMERA,
                                  provenance={"note": "test"}, log=lines.append)
    e = load_encoder(str(path))
    prov = e.provenance
    assert prov["final_train_loss"] < prov["initial_train_loss"]
    assert prov["frames"] == 48 and prov["houses"] == [1000] and prov["epochs"] == 2
    assert prov["note"] == "test" and "git_revision" in prov and prov["command"]
    assert len(prov["history"]) == 2
    for key in ("loss", "rgb_presence_acc", "rgb_presence_map", "near", "depth_map_l1_m"):
        assert key in prov["val_metrics"]
    assert any("val:" in line for line in lines)
    f_rgb, f_depth = e.encode(*_images(2))
    assert f_rgb.shape == (2, 256) and f_depth.shape == (2, 128)


def test_pretrain_is_deterministic(frames, tmp_path):
    kw = dict(data=frames, epochs=1, batch=16, seed=1, progress=False, log=lambda _: None)
    a = SmallCNNEncoder.load(pretrain_small_encoder(tmp_path / "a.safetensors", **kw))
    b = SmallCNNEncoder.load(pretrain_small_encoder(tmp_path / "b.safetensors", **kw))
    assert a.fingerprint == b.fingerprint


def test_pretrain_command_errors_are_one_line(tmp_path):
    runner = CliRunner()
    result = runner.invoke(encoders_pretrain, ["--help"])
    assert result.exit_code == 0 and "--frames" in result.output
    result = runner.invoke(encoders_pretrain, ["--houses", "0", "--out", str(tmp_path / "x.st")])
    assert result.exit_code == 2
    assert result.output.strip().startswith("rimbench: error:") and "houses" in result.output


def test_safetensors_header_parsing_is_strict():
    from rimbench.policies.checkpoint import safetensors_header

    assert safetensors_header(b"") is None
    assert safetensors_header(struct.pack("<Q", 2) + b"{}") == {}
    assert safetensors_header(struct.pack("<Q", 999) + b"{}") is None
