"""Fuzzing of the file readers: damaged episode files, checkpoints, encoder files and
episodes.jsonl results give one clear error or a correct load, never a traceback or a hang.

Real files (a shipped episode split, a small one saved by EpisodeSet.save, a tiny policy
checkpoint, the shipped small-CNN encoder, an episodes.jsonl written by the runner's own
writer) are damaged with a seeded rng: cut at a random length, random bytes flipped,
inserted or deleted, and digits or letters swapped for others (which keeps the syntax, so
the damage reaches the field checks). Gzip files are also damaged inside their JSON and
gzipped again, and safetensors files inside their JSON header with the length prefix fixed
up, so those layers are fuzzed too, not only the CRC or the length check.

Each variant must load as the right kind of object or raise RimbenchError with a one-line
message naming the file. The loads run in a child process in which SIGALRM (default action:
terminate) bounds every load, so a hang, even inside C code, kills the child and names the
variant, and whose address space is capped, so a corrupt size that makes a reader allocate
gigabytes fails instead of taking the machine's memory.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import os
import random
import resource
import signal
import struct
import subprocess
import sys
import traceback
from collections import Counter
from pathlib import Path

SEED = 20
LOAD_LIMIT_S = 20              # one load taking longer is a hang (generous: the CI box is shared)
MEMORY_HEADROOM = 4 << 30      # bytes of address space a child may add after its warm-up
DIGITS, LETTERS = b"0123456789", b"abcdefghijklmnopqrstuvwxyz"


# ----------------------------------------------------------------------------- mutations

def _replace_in_class(rng: random.Random, data: bytes, alphabet: bytes) -> tuple[str, bytes]:
    """One byte of `alphabet` (a digit or a letter) swapped for another one of it."""
    positions = [i for i, b in enumerate(data) if b in alphabet]
    if not positions:
        return "no-op", data
    pos = rng.choice(positions)
    new = rng.choice([b for b in alphabet if b != data[pos]])
    return f"swap@{pos}", data[:pos] + bytes([new]) + data[pos + 1:]


def mutate(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    """(label, damaged copy of data): one random damage, labelled to reproduce it."""
    op = rng.choice(("truncate", "flip", "insert", "delete", "digit", "letter"))
    pos = rng.randrange(max(1, len(data)))
    if op == "truncate":
        return f"truncate@{pos}", data[:pos]
    if op == "flip":
        out = bytearray(data)
        spots = sorted(rng.randrange(len(data)) for _ in range(rng.randint(1, 4)))
        for spot in spots:
            out[spot] ^= rng.randrange(1, 256)
        return f"flip@{spots}", bytes(out)
    if op == "insert":
        extra = rng.randbytes(rng.randint(1, 8))
        return f"insert@{pos}:{extra.hex()}", data[:pos] + extra + data[pos:]
    if op == "delete":
        n = rng.randint(1, 64)
        return f"delete@{pos}+{n}", data[:pos] + data[pos + n:]
    label, out = _replace_in_class(rng, data, DIGITS if op == "digit" else LETTERS)
    return f"{op}-{label}", out


def mutate_gzip_json(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    """Damage inside the decompressed JSON, gzipped again (a valid gzip stream)."""
    label, inner = mutate(rng, gzip.decompress(data))
    return f"json-{label}", gzip.compress(inner, mtime=0)


def mutate_safetensors_header(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    """Damage inside the JSON header, with the 8-byte length prefix matching the new header."""
    (n,) = struct.unpack("<Q", data[:8])
    label, header = mutate(rng, data[8:8 + n])
    return f"header-{label}", struct.pack("<Q", len(header)) + header + data[8 + n:]


def damaged(damage, count: int):
    """Variants: `count` random damages of the file by `damage`."""
    def variants(rng: random.Random, data: bytes):
        return (damage(rng, data) for _ in range(count))
    return variants


DEEP = b"[" * 100_000   # nesting deeper than any JSON parser's recursion limit


# Hand-made variants (the rng is unused: same signature as damaged()'s)
def absurd_gzip(rng: random.Random, data: bytes):
    yield "empty", b""
    yield "json-deep-nesting", gzip.compress(DEEP, mtime=0)
    yield "json-not-an-object", gzip.compress(b"[1, 2, 3]", mtime=0)


def absurd_safetensors(rng: random.Random, data: bytes):
    """Header lengths a reader must not believe (nor allocate), and a deeply nested header."""
    yield "empty", b""
    for n in (2 ** 60, 2 ** 64 - 1, len(data), len(data) - 7, 0, 1):
        yield f"header-length={n}", struct.pack("<Q", n) + data[8:]
    deep = b'{"__metadata__":' + DEEP
    yield "header-deep-nesting", struct.pack("<Q", len(deep)) + deep


def absurd_jsonl(rng: random.Random, data: bytes):
    first, rest = data.split(b"\n", 1)
    yield "empty", b""
    yield "deep-nesting-line", DEEP + b"\n" + rest
    yield "not-an-object-line", b"[1, 2]\n" + rest
    yield "metric-not-a-number", first.replace(b'"success":0.0', b'"success":"yes"') + b"\n" + rest


# ----------------------------------------------------------------------------- the readers

def _load_episodes(path: Path):
    from rimbench.tasks.episodes import Episode, EpisodeSet

    episodes = EpisodeSet.load(path)
    assert isinstance(episodes, EpisodeSet) and episodes.episodes
    ids = [e.episode_id for e in episodes.episodes]
    assert len(set(ids)) == len(ids)
    for episode in episodes.episodes:   # what the env and the runner read of it
        assert isinstance(episode, Episode) and isinstance(episode.info, dict)
        assert all(isinstance(getattr(episode, f), str)
                   for f in ("episode_id", "scene_id", "object_category"))
        assert episode.scene_id in episodes.scene_hashes
        _assert_numbers(episode.start_position, 3)
        _assert_numbers(episode.start_rotation, 4)
        for goal in episodes.goals(episode):
            _assert_numbers(goal.position, 3)
            for view in goal.view_points:
                _assert_numbers(view.position, 3)
                _assert_numbers(view.rotation, 4)


def _assert_numbers(values, n: int) -> None:
    assert len(values) == n and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                    for v in values), values


def _load_checkpoint(path: Path):
    from torch import nn

    from rimbench.policies.checkpoint import load_checkpoint, read_checkpoint_meta
    from rimbench.policies.registry import model_class, model_kinds

    meta = read_checkpoint_meta(path)
    assert isinstance(meta, dict) and meta["kind"] in model_kinds()
    model = load_checkpoint(path)
    assert isinstance(model, nn.Module) and type(model) is model_class(meta["kind"])


def _load_encoder(path: Path):
    import torch

    from rimbench.policies.encoders import SmallCNNEncoder, read_encoder_file

    meta, tensors = read_encoder_file(path)
    assert isinstance(meta, dict) and all(isinstance(t, torch.Tensor) for t in tensors.values())
    # SmallCNNEncoder.load is what load_encoder(path) runs, without its per-path cache (the
    # variants share one path, and a flipped byte keeps the size and maybe the mtime)
    encoder = SmallCNNEncoder.load(path)
    assert isinstance(encoder, SmallCNNEncoder)


def _load_results(path: Path):
    from rimbench.tasks.metrics import DEFAULT_KEYS as METRIC_KEYS
    from rimbench.tasks.results import read_episode_results

    records = read_episode_results(path)
    for record in records:
        assert isinstance(record, dict) and isinstance(record["episode_id"], (str, int))
        assert all(isinstance(record.get(k, 0.0), (int, float)) for k in METRIC_KEYS)
    # repairing keeps what was read, and a repaired file reads the same again
    assert read_episode_results(path, repair=True) == records
    assert read_episode_results(path) == records


# reader -> (load and check function, the name its variants are written under)
READERS = {"episodes": (_load_episodes, "variant.json.gz"),
           "checkpoint": (_load_checkpoint, "variant.safetensors"),
           "encoder": (_load_encoder, "variant-encoder.safetensors"),
           "results": (_load_results, "episodes.jsonl")}


def make_sources(root: Path) -> list[tuple[str, str, Path, object]]:
    """(name, reader, original file, variants) of every fuzzed file; variants(rng, data)
    yields (label, damaged bytes)."""
    from rimbench.policies.encoders import shipped_path
    from rimbench.policies.checkpoint import save_checkpoint
    from rimbench.policies.config import CONFIGS
    from rimbench.policies.registry import make_model
    from rimbench.resources import data_path
    from rimbench.tasks.episodes import EpisodeSet
    from rimbench.tasks.results import ResultWriter as _ResultWriter

    shipped_episodes = data_path("tasks", "episodes", "objectnav-habitat", "val.json.gz")
    # a small split in the same format: 6 episodes, 2 view points per goal (a fast load)
    full = EpisodeSet.load(shipped_episodes)
    episodes = full.episodes[:6]
    keys = {f"{e.scene_id}_{e.object_category}" for e in episodes}
    goals = {k: [dataclasses.replace(g, view_points=g.view_points[:2]) for g in v]
             for k, v in full.goals_by_category.items() if k in keys}
    small = EpisodeSet(full.benchmark, full.split, episodes, goals,
                       {e.scene_id: full.scene_hashes[e.scene_id] for e in episodes},
                       full.category_to_task_category_id).save(root / "small.json.gz")

    checkpoint = save_checkpoint(root / "tiny-gru.safetensors",
                                 make_model("gru", CONFIGS["tiny"]), CONFIGS["tiny"])

    results = root / "original-episodes.jsonl"
    writer = _ResultWriter(results)
    for i, e in enumerate(episodes):
        writer.write({"episode_id": e.episode_id, "episode_index": i, "scene_id": e.scene_id,
                      "object_category": e.object_category, "success": 0.0, "spl": 0.0,
                      "soft_spl": 0.125, "distance_to_goal": 3.5, "oracle_success": 0.0,
                      "path_length": 0.75, "steps": 4.0, "collisions": 1.0,
                      "geodesic_distance": e.info["geodesic_distance"], "seed": 1000 + i,
                      "trajectory": [[1.0, 2.0], [1.25, 2.0], [1.25, 2.0], [1.5, 2.0], [1.5, 2.0]],
                      "actions": [1, 2, 1, 3], "wall_time_s": 0.25})
    writer.close()

    return [("episodes-small", "episodes", small, damaged(mutate, 80)),
            ("episodes-small-json", "episodes", small, damaged(mutate_gzip_json, 120)),
            ("episodes-absurd", "episodes", small, absurd_gzip),
            ("episodes-shipped", "episodes", shipped_episodes, damaged(mutate, 20)),
            ("checkpoint", "checkpoint", checkpoint, damaged(mutate, 60)),
            ("checkpoint-header", "checkpoint", checkpoint, damaged(mutate_safetensors_header, 60)),
            ("checkpoint-absurd", "checkpoint", checkpoint, absurd_safetensors),
            ("encoder", "encoder", shipped_path(), damaged(mutate, 40)),
            ("encoder-header", "encoder", shipped_path(), damaged(mutate_safetensors_header, 60)),
            ("encoder-absurd", "encoder", shipped_path(), absurd_safetensors),
            ("results", "results", results, damaged(mutate, 100)),
            ("results-absurd", "results", results, absurd_jsonl)]


# ----------------------------------------------------------------------------- the child

def _limit_memory() -> None:
    """Cap the address space at what the process maps now plus MEMORY_HEADROOM."""
    status = Path("/proc/self/status").read_text()
    mapped = int(next(line for line in status.splitlines() if line.startswith("VmSize:")).split()[1])
    cap = mapped * 1024 + MEMORY_HEADROOM
    resource.setrlimit(resource.RLIMIT_AS, (cap, resource.getrlimit(resource.RLIMIT_AS)[1]))


def _report(**fields) -> None:
    print(json.dumps(fields), flush=True)


def fuzz(root: Path) -> None:
    """Load every variant under the time and memory limits; one JSON line per event."""
    sources = make_sources(root)
    for name, reader, original, _ in sources:   # warm-up: imports, thread pools, caches
        READERS[reader][0](original)
    _limit_memory()
    signal.signal(signal.SIGALRM, signal.SIG_DFL)   # a hang anywhere ends the process
    rng = random.Random(SEED)
    for name, reader, original, variants in sources:
        load, file_name = READERS[reader]
        path = root / file_name
        for label, variant in variants(rng, original.read_bytes()):
            path.write_bytes(variant)
            _report(start=f"{name} {label}")
            signal.alarm(LOAD_LIMIT_S)
            try:
                load(path)
            except Exception as exc:   # noqa: BLE001 - sorted into clear errors and failures
                signal.alarm(0)
                _report(**_classify(exc, path, name, label))
            else:
                signal.alarm(0)
                _report(source=name, label=label, outcome="loaded")


def _classify(exc: Exception, path: Path, name: str, label: str) -> dict:
    from rimbench.errors import RimbenchError

    message = str(exc)
    if isinstance(exc, RimbenchError) and "\n" not in message and str(path) in message:
        return {"source": name, "label": label, "outcome": "error", "message": message}
    where = traceback.extract_tb(exc.__traceback__)[-1]
    return {"source": name, "label": label, "outcome": "failure",
            "message": f"{type(exc).__name__}: {message[:300]} "
                       f"(at {Path(where.filename).name}:{where.lineno})"}


# ----------------------------------------------------------------------------- the test

def test_damaged_files_give_one_clear_error_or_load(tmp_path):
    import rimbench

    # the child must import the rimbench under test, not another installed copy
    source = str(Path(rimbench.__file__).resolve().parents[1])
    path = os.pathsep.join(filter(None, (source, os.environ.get("PYTHONPATH"))))
    env = {**os.environ, "PYTHONPATH": path}
    proc = subprocess.run([sys.executable, __file__, str(tmp_path)], capture_output=True,
                          text=True, env=env, timeout=600)
    events = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    results = [e for e in events if "outcome" in e]
    if proc.returncode != 0:
        started = [e["start"] for e in events if "start" in e]
        last = started[-1] if started else "before the first variant"
        reason = ("timed out (a hang)" if proc.returncode == -signal.SIGALRM
                  else f"exited {proc.returncode}")
        raise AssertionError(f"the fuzzing child {reason} at variant {last}:\n{proc.stderr[-3000:]}")
    failures = [f"{e['source']} {e['label']}: {e['message']}" for e in results
                if e["outcome"] == "failure"]
    counts = Counter((e["source"], e["outcome"]) for e in results)
    print("\n".join(f"{source:22s} {outcome:8s} {n}"
                    for (source, outcome), n in sorted(counts.items())))
    assert not failures, f"{len(failures)} of {len(results)} variants:\n" + "\n".join(failures)
    assert len(results) >= 500
    for source in ("episodes-small-json", "checkpoint", "results"):   # damage that still loads
        assert counts[(source, "loaded")] > 0, source


if __name__ == "__main__":
    fuzz(Path(sys.argv[1]))
