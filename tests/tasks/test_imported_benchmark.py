"""An imported scan becomes a benchmark without Python: `scenes show import/...`, `episodes
generate --scene import/...` and `run --episode-file`, here on the importer tests' apartment."""

from __future__ import annotations

import json

from click.testing import CliRunner

from rimbench.cli import main
from rimbench.scenes.house import house_dir, save_house
from rimbench.scenes.importer import import_scene
from rimbench.tasks.episodes import EpisodeSet
from tests.scenes.test_importer import FAST, fixture_files  # noqa: F401 - the fixture


def test_imported_scene_to_episodes_to_run(fixture_files, tmp_path, monkeypatch):  # noqa: F811
    from rimbench import resources

    monkeypatch.setenv("RIMBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(resources, "_WRITABLE_CACHES", set())
    house = import_scene(fixture_files["glb"], fixture_files["labels"], params=FAST)
    save_house(house, house_dir(house.scene_id))
    assert house.scene_id.startswith("import/")
    runner = CliRunner()

    shown = runner.invoke(main, ["scenes", "show", house.scene_id, "--robot", "habitat_agent",
                                 "--views", "1", "--out", str(tmp_path / "map.png")])
    assert shown.exit_code == 0, shown.output
    assert (tmp_path / "map.png").stat().st_size > 1000

    episodes = tmp_path / "apartment.json.gz"
    made = runner.invoke(main, ["episodes", "generate", "--benchmark", "objectnav-habitat",
                                "--split", "val", "--scene", house.scene_id, "--per-house", "3",
                                "--out", str(episodes)])
    assert made.exit_code == 0, made.output
    episode_set = EpisodeSet.load(episodes)
    assert {e.scene_id for e in episode_set.episodes} == {house.scene_id}
    assert len(episode_set.episodes) == 3
    assert episode_set.scene_hashes == {house.scene_id: house.content_hash}
    again = runner.invoke(main, ["episodes", "generate", "--benchmark", "objectnav-habitat",
                                 "--split", "val", "--scene", house.scene_id, "--per-house", "3",
                                 "--out", str(tmp_path / "again.json.gz")])
    assert again.exit_code == 0
    assert EpisodeSet.load(tmp_path / "again.json.gz").episodes == episode_set.episodes

    out = tmp_path / "oracle"
    ran = runner.invoke(main, ["run", "--policy", "oracle", "--benchmark", "objectnav-habitat",
                               "--episode-file", str(episodes), "--plots", "0", "--out", str(out)])
    assert ran.exit_code == 0, ran.output
    assert json.loads((out / "summary.json").read_text())["overall"]["success"]["mean"] == 1.0

    no_out = runner.invoke(main, ["episodes", "generate", "--scene", house.scene_id])
    assert no_out.exit_code == 2 and "--out" in no_out.output
    unknown = runner.invoke(main, ["scenes", "show", "import/nothing-here", "--out",
                                   str(tmp_path / "x.png")])
    assert unknown.exit_code == 2 and "unknown scene 'import/nothing-here'" in unknown.output


def test_scenes_import_refuses_a_scan_over_its_memory_budget(fixture_files, tmp_path,  # noqa: F811
                                                             monkeypatch):
    from rimbench import resources

    monkeypatch.setenv("RIMBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(resources, "_WRITABLE_CACHES", set())
    result = CliRunner().invoke(main, ["scenes", "import", str(fixture_files["glb"]), "--labels",
                                       str(fixture_files["labels"]), "--max-memory-gb", "0.01"])
    message = result.output.strip()
    assert result.exit_code == 2 and "\n" not in message, message
    assert "apartment.glb" in message and "--max-memory-gb" in message
    assert not (tmp_path / "cache" / "houses").exists() or not any((tmp_path / "cache" / "houses").iterdir())
