"""The click command `rimbench study`, also `rimbench camera-study` (registered on the main
group in rimbench/cli.py). Like the CLI's own, it imports the library in its body, so `rimbench
--help` stays fast."""

from __future__ import annotations

import click

from rimbench.errors import RimbenchError, user_errors

# rimbench.training.study.STAGES, spelled out (importing it loads torch and MuJoCo);
# tests/training/test_camera_study.py checks that they agree
STAGES = ("demos", "train", "eval", "cross", "report")


@click.command("camera-study")
@click.argument("study", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="study folder (default: the file's `out`, else runs/camera-study/NAME)")
@click.option("--stage", "stages", type=click.Choice(STAGES), multiple=True,
              help="run only this stage (repeatable; default: all, in the order "
                   + ", ".join(STAGES) + ")")
@click.option("--workers", type=int, default=1, show_default=True,
              help="processes for demo rendering and evaluation")
@click.option("--variant", "variants", multiple=True,
              help="run only this variant's demos, train, eval and cross (repeatable; e.g. one "
                   "process per core, each with its own variants); the report waits for all")
@user_errors
def camera_study(study, out, stages, workers, variants):
    """Train and evaluate a policy recipe per variant of STUDY.toml (resumable).

    A variant changes the camera (the shared demos re-rendered with it, or demos collected
    for another robot), the pose input, or the model (policy, ModelConfig fields, seed: the
    paper's Tables 1-3); each trains and is evaluated, and with `cross = true` every
    checkpoint also runs under every other camera. Writes table.md/.csv, cross.md/.csv,
    plot.png and the leaderboard into the study folder (docs/camera-study.md)."""
    from rimbench.training.study import run_study

    if workers < 1:
        raise RimbenchError(f"--workers {workers}: must be >= 1")
    folder = run_study(study, out=out, stages=stages or STAGES, workers=workers,
                       log=click.echo, variants=variants)
    click.echo(f"study: {folder}")
