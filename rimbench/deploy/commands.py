"""The click commands `rimbench serve` and `rimbench export` (registered on the main group
in rimbench/cli.py). Like the CLI's own, each imports the library it calls in its body, so
`rimbench --help` stays fast."""

from __future__ import annotations

import click

from rimbench.errors import user_errors

POLICIES = ("rim", "gru", "episodic", "fbe", "random")


@click.command("serve")
@click.option("--policy", type=click.Choice(POLICIES), required=True)
@click.option("--benchmark", default="objectnav-tiago", show_default=True,
              help="benchmark name or TOML (its camera, categories, robot)")
@click.option("--checkpoint", type=click.Path(dir_okay=False, exists=True), default=None,
              help="learned policies: a checkpoint (default: the benchmark's shipped one)")
@click.option("--lidar-guard", type=click.FloatRange(min=0), default=None,
              help="learned policies: the lidar guard's range in m (0 off; default 0.5)")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="address to listen on (0.0.0.0: every interface)")
@click.option("--port", type=click.IntRange(0, 65535), required=True)
@click.option("--token", default=None, envvar="RIMBENCH_SERVE_TOKEN",
              help="require 'Authorization: Bearer TOKEN' (or set RIMBENCH_SERVE_TOKEN)")
@click.option("--max-request-mb", type=click.FloatRange(min=0, min_open=True), default=16.0,
              show_default=True, help="largest request body, packed or unpacked")
@click.option("--max-sessions", type=click.IntRange(min=1), default=8, show_default=True)
@click.option("--verbose", is_flag=True, help="log every request")
@user_errors
def serve(policy, benchmark, checkpoint, lidar_guard, host, port, token, max_request_mb,
          max_sessions, verbose):
    """Serve a policy over HTTP to a robot (docs/robot-interface.md)."""
    from rimbench.deploy.server import build_service, make_server

    service = build_service(policy, benchmark, checkpoint, lidar_guard, max_sessions)
    server = make_server(service, host, port, token, max_request_mb, verbose)
    address = f"http://{server.server_address[0]}:{server.server_address[1]}"
    click.echo(f"rimbench: serving {policy} on {service.contract.benchmark} at {address} "
               f"({'token required' if token else 'no token'}); Ctrl-C stops", err=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


@click.command("export")
@click.option("--policy", type=click.Choice(["rim", "gru"]), required=True)
@click.option("--format", "fmt", type=click.Choice(["torchscript"]), default="torchscript",
              show_default=True, help="TorchScript (ONNX would need onnxruntime, not a dependency)")
@click.option("--out", type=click.Path(dir_okay=False), required=True)
@click.option("--benchmark", default="objectnav-tiago", show_default=True)
@click.option("--checkpoint", type=click.Path(dir_okay=False, exists=True), default=None)
@user_errors
def export(policy, fmt, out, benchmark, checkpoint):
    """Export one policy step that runs with torch alone (docs/robot-interface.md)."""
    from rimbench.deploy.export import export_policy
    from rimbench.io import check_writable, file_sha256

    check_writable(out, kind="file", what="--out")
    meta = export_policy(policy, out, benchmark, checkpoint, fmt)
    rules = [r for r, on in (("sampled moves", meta["sample"]),
                             ("sampled stop", meta["sample"] and meta["sample_stop"]),
                             ("no turn undone", meta["no_reversal"]),
                             (f"stop gate {meta['stop_gate']:g}", meta["stop_gate"]),
                             (f"stop area {meta['stop_area']:g}", meta["stop_area"]),
                             (f"stop threshold {meta['stop_threshold']:g}", meta["stop_threshold"])) if on]
    click.echo(f"wrote {out} ({policy} from {meta['checkpoint']}, memory "
               f"{tuple(meta['memory_shape'])}, {', '.join(rules) or 'argmax'}, "
               f"sha256 {file_sha256(out)[:16]})")
