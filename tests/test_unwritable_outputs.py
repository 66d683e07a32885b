"""Every command that writes refuses an output it cannot write on one line (exit 2), before
any work and without leaving anything behind: a read-only place, or a path through a file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from click.testing import CliRunner

from rimbench.cli import main
from rimbench.errors import RimbenchError
from rimbench.io import check_writable


@pytest.fixture(scope="module")
def read_only(tmp_path_factory) -> Path:
    """A directory nothing can be created in: a mode-0555 one for a normal user; for root
    (whom modes do not stop) sysfs, which refuses new entries."""
    locked = tmp_path_factory.mktemp("locked")
    locked.chmod(stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP)
    for candidate in (locked, Path("/sys")):
        try:
            probe = candidate / "rimbench-probe"
            probe.mkdir()
        except OSError:
            return candidate
        probe.rmdir()
    pytest.skip("no read-only directory available on this machine")


def commands(bad: Path, tmp: Path) -> dict[str, list[str]]:
    file_bad = str(bad / "out" / "file.png")
    return {
        "run": ["run", "--policy", "random", "--benchmark", "objectnav-habitat", "--episodes", "1",
                "--out", str(bad / "results")],
        "leaderboard": ["leaderboard", str(tmp / "some-run"), "--out", str(bad / "board")],
        "demos collect": ["demos", "collect", "--benchmark", "objectnav-habitat", "--episodes", "1",
                          "--out", str(bad / "demos")],
        "demos refeature": ["demos", "refeature", str(tmp / "demos"), "--out", str(bad / "demos")],
        "encoders pretrain": ["encoders", "pretrain", "--out", str(bad / "encoder.safetensors")],
        "train": ["train", "--policy", "gru", "--demos", str(tmp / "demos"), "--out", str(bad / "run")],
        "train --export": ["train", "--policy", "gru", "--demos", str(tmp / "demos"), "--out",
                           str(tmp / "run"), "--export", str(bad / "model.safetensors")],
        "scenes show": ["scenes", "show", "7", "--out", file_bad],
        "robot show": ["robot", "show", "habitat_agent", "--out", file_bad],
        "episodes generate": ["episodes", "generate", "--benchmark", "objectnav-habitat",
                              "--out", str(bad / "episodes.json.gz")],
    }


@pytest.mark.parametrize("name", list(commands(Path("/x"), Path("/y"))))
def test_command_refuses_unwritable_output_on_one_line(name, read_only, tmp_path):
    args = commands(read_only, tmp_path)[name]
    before = sorted(os.listdir(read_only)) if read_only != Path("/sys") else None
    result = CliRunner().invoke(main, args)
    message = result.output.strip()
    assert result.exit_code == 2, (result.exit_code, message, result.exception)
    assert message.startswith("rimbench: error:") and "\n" not in message, message
    assert str(read_only) in message and "Traceback" not in message
    if before is not None:
        assert sorted(os.listdir(read_only)) == before
    assert not (tmp_path / "run").exists()


def test_scenes_import_refuses_an_unwritable_cache(read_only, tmp_path, monkeypatch):
    from rimbench import resources

    monkeypatch.setenv("RIMBENCH_CACHE", str(read_only / "cache"))
    monkeypatch.setattr(resources, "_WRITABLE_CACHES", set())
    result = CliRunner().invoke(main, ["scenes", "import", str(tmp_path / "scan.glb"),
                                       "--labels", str(tmp_path / "labels.json")])
    message = result.output.strip()
    assert result.exit_code == 2 and message.startswith("rimbench: error: cache"), message
    assert "RIMBENCH_CACHE" in message and "\n" not in message


def test_a_path_through_a_file_is_refused(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(RimbenchError, match="is not a directory"):
        check_writable(blocker / "results")
    with pytest.raises(RimbenchError, match="is a directory"):
        check_writable(tmp_path, kind="file")
    assert check_writable(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()   # the check creates nothing
