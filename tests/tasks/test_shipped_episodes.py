"""The committed episode sets still match the houses this machine builds.

A library release that changes a house (manifold3d 4.0 did, before the canonical meshes
were shipped) makes every committed episode set, result and checkpoint unusable; this
fails CI on such a machine, naming the installed versions. A fixed sample of houses from
each set, built from their seeds with a fresh cache; tools/check_drift.py checks them all.
Houses are the same on every CPU (tests/scenes/test_exact.py), so this fails on any machine.
"""

import numpy as np
import pytest

from rimbench.resources import library_versions
from rimbench.scenes import canonical, convex
from rimbench.tasks import episodes
from rimbench.tasks.benchmark import get_benchmark
from rimbench.tasks.episodes import check_episode_set


SAMPLE = {("objectnav-tiago", "val"): "rimbench-v1/house_000003",
          ("objectnav-tiago", "test"): "rimbench-v1/house_000507",
          ("objectnav-habitat", "val"): "rimbench-v1/house_000012",
          ("objectnav-habitat", "test"): "rimbench-v1/house_000515",
          ("objectnav-tiago", "val-large"): "rimbench-v1/house_003041",
          ("objectnav-habitat", "val-large"): "rimbench-v1/house_003066"}


@pytest.mark.parametrize("benchmark,split", sorted(SAMPLE))
def test_committed_episodes_match_the_houses_built_here(benchmark, split, tmp_path, monkeypatch):
    monkeypatch.setenv("RIMBENCH_CACHE", str(tmp_path / "cache"))
    convex.clear_memory_cache()
    problems = check_episode_set(get_benchmark(benchmark), split, scenes=[SAMPLE[benchmark, split]])
    assert not problems, (f"{benchmark}/{split}: the houses built with {library_versions()} are "
                          f"not the ones its episodes were made for:\n" + "\n".join(problems[:10]))


def test_the_check_reports_a_changed_house(monkeypatch):
    real = episodes.generate_house

    def moved(seed, *args):
        house = real(seed, *args)
        house.xml = house.xml.replace("<worldbody>", "<worldbody><geom size='0.1'/>", 1)
        return house

    monkeypatch.setattr(episodes, "generate_house", moved)   # the name check_episode_set calls
    problems = check_episode_set(get_benchmark("objectnav-tiago"), "val",
                                 scenes=["rimbench-v1/house_000003"])
    assert len(problems) == 1 and "content hash" in problems[0]


def test_houses_read_the_shipped_canonical_meshes(monkeypatch):
    from rimbench.scenes import assets

    def no_booleans(*args, **kwargs):
        raise AssertionError("a boolean ran while building an asset")

    monkeypatch.setattr(assets, "_boolean", no_booleans)
    for kind in assets.asset_kinds():
        for variant in range(assets.num_variants(kind)):
            assets.make_asset(kind, variant, seed=3)
    stored = canonical._store()
    assert len(stored) == 18 and all(v.dtype == np.float64 for v, _ in stored.values())


def test_a_damaged_canonical_store_is_one_error(tmp_path, monkeypatch):
    from rimbench.errors import RimbenchError

    npz, manifest = canonical.store_paths()
    (tmp_path / "canonical.npz").write_bytes(npz.read_bytes())
    text = manifest.read_text()
    digest = canonical._store()["tub(2)"]
    (tmp_path / "canonical.json").write_text(text.replace(canonical.mesh_digest(*digest), "0" * 64))
    monkeypatch.setattr(canonical, "store_paths", lambda: (tmp_path / "canonical.npz",
                                                           tmp_path / "canonical.json"))
    canonical._store.cache_clear()
    try:
        with pytest.raises(RimbenchError, match=r"canonical mesh 'tub\(2\)' does not match"):
            canonical._store()
    finally:
        canonical._store.cache_clear()


def test_episodes_check_command_exits_1_on_a_difference(monkeypatch):
    from click.testing import CliRunner

    from rimbench.cli import main

    monkeypatch.setattr(episodes, "check_episode_set",
                        lambda *a, **k: ["rimbench-v1/house_000003: content hash 0, val.json.gz records 1"])
    result = CliRunner().invoke(main, ["episodes", "check", "--split", "val", "--houses", "1"])
    assert result.exit_code == 1 and "content hash 0" in result.output
    assert "numpy" in result.output          # names the installed library versions
    monkeypatch.setattr(episodes, "check_episode_set", lambda *a, **k: [])
    result = CliRunner().invoke(main, ["episodes", "check", "--split", "val", "--houses", "1"])
    assert result.exit_code == 0 and "1 houses match val.json.gz" in result.output
