"""`rimbench serve` and `rimbench export` as click commands (rimbench/cli.py registers them)."""

from __future__ import annotations

import threading
from http.server import ThreadingHTTPServer

import torch
from click.testing import CliRunner

from rimbench.deploy.client import PolicyClient
from rimbench.deploy.commands import export, serve
from rimbench.resources import data_path


def test_serve_answers_then_stops(monkeypatch):
    seen = {}
    original = ThreadingHTTPServer.serve_forever

    def serve_once(self, *args, **kwargs):   # talk to the server, then stop it
        thread = threading.Thread(target=original, args=(self,), daemon=True)
        thread.start()
        host, port = self.server_address[:2]
        client = PolicyClient(f"http://{host}:{port}", token="tok")
        seen["health"] = client.health()
        seen["contract"] = client.contract()
        self.shutdown()
        thread.join()

    monkeypatch.setattr(ThreadingHTTPServer, "serve_forever", serve_once)
    result = CliRunner().invoke(serve, ["--policy", "random", "--port", "0", "--token", "tok",
                                        "--benchmark", "objectnav-habitat"])
    assert result.exit_code == 0, result.output
    assert "serving random on objectnav-habitat" in result.output
    assert seen["health"]["policy"] == "random" and seen["health"]["capacity"] == 8
    assert "lidar" not in seen["contract"]["required"]


def test_serve_refuses_bad_options():
    runner = CliRunner()
    result = runner.invoke(serve, ["--policy", "random", "--port", "0", "--lidar-guard", "0.3"])
    assert result.exit_code == 2 and "options of the learned policies" in result.output
    assert len(result.output.strip().splitlines()) == 1
    result = runner.invoke(serve, ["--policy", "rim", "--port", "0", "--max-request-mb", "0"])
    assert result.exit_code == 2 and "--max-request-mb" in result.output
    result = runner.invoke(serve, ["--policy", "dqn", "--port", "0"])
    assert result.exit_code == 2 and "dqn" in result.output


def test_export_writes_a_loadable_archive(tmp_path):
    runner = CliRunner()
    out = tmp_path / "nested" / "gru.pt"
    result = runner.invoke(export, ["--policy", "gru", "--out", str(out)])      # the default
    assert result.exit_code == 0, result.output
    assert (f"wrote {out} (gru from gru-cpu-small.safetensors" in result.output
            and "sampled moves, stop gate 0.5" in result.output)
    net = torch.jit.load(str(out))
    h, w = 120, 160
    logits, memory, goal, area = net(torch.zeros(1, h, w, 3, dtype=torch.uint8), torch.ones(1, h, w, 1),
                                     torch.zeros(1, 2), torch.zeros(1, 1), torch.zeros(1, dtype=torch.long),
                                     torch.full((1,), 6), torch.zeros(1, dtype=torch.long), net.initial_memory)
    assert logits.shape == (1, 6) and memory.shape == net.initial_memory.shape
    assert goal.shape == (1,) and 0.0 < float(goal) < 1.0        # its detector's P(goal in view)
    assert area.shape == (1,) and 0.0 < float(area) < 1.0        # and the goal's pixel fraction
    argmax = str(data_path("baselines", "checkpoints", "gru-cpu-small.safetensors"))   # paper recipe
    result = runner.invoke(export, ["--policy", "gru", "--checkpoint", argmax, "--out", str(out)])
    assert result.exit_code == 0 and "memory (2, 1, 128), argmax, sha256" in result.output
    result = runner.invoke(export, ["--policy", "rim", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "is a directory" in result.output
    result = runner.invoke(export, ["--policy", "rim", "--format", "onnx", "--out", str(out)])
    assert result.exit_code == 2 and "onnx" in result.output
