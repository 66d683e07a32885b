"""The rimbench command line: thin wrappers that parse options and call one library function.

Each command imports the library it calls inside its own body, on purpose: `rimbench --help`
or `rimbench camera list` must not load MuJoCo, torch and the scene stack (seconds)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import shlex
import sys
from pathlib import Path

import click

from rimbench.errors import RimbenchError, user_errors
from rimbench.io import check_writable


# The camera options: option -> (its keyword for Benchmark.camera / Embodiment.camera, type, help).
CAMERA_OPTIONS = {
    "--camera": ("preset", str, "camera preset (see `rimbench camera list`)"),
    "--width": ("width", int, "image width (px)"),
    "--height": ("height", int, "image height (px)"),
    "--hfov": ("hfov_deg", float, "horizontal field of view (deg)"),
    "--vfov": ("vfov_deg", float, "vertical field of view (deg)"),
    "--camera-height": ("height_m", float, "optical centre above the floor (m)"),
    "--tilt": ("tilt_deg", float, "pitch from the horizon (deg, negative = down)"),
    "--mount": ("mount", str, "mount link of the camera"),
    "--depth-min": ("depth_min", float, "near end of the depth range (m)"),
    "--depth-max": ("depth_max", float, "far end of the depth range (m)"),
    "--depth-noise": ("noise", click.Choice(["none", "d435"]), "depth noise model"),
}


def camera_options(function):
    """--camera PRESET plus an override for every CameraSpec field, handed to the command as
    one `camera` dict of the options given, in the camera resolver's keywords (preset=NAME,
    CameraSpec fields; --depth-min/--depth-max as depth_range with None for an end not given)."""
    @functools.wraps(function)
    def command(*args, **kwargs):
        given = {key: kwargs.pop(key) for key, _, _ in CAMERA_OPTIONS.values()}
        near, far = given.pop("depth_min"), given.pop("depth_max")
        camera = {key: value for key, value in given.items() if value is not None}
        if near is not None or far is not None:
            camera["depth_range"] = (near, far)
        return function(*args, camera=camera, **kwargs)

    for option, (key, kind, text) in reversed(CAMERA_OPTIONS.items()):
        command = click.option(option, key, type=kind, default=None, help=text)(command)
    return command


def resolve_camera_options(resolver, camera: dict, **settings):
    """The CameraSpec `resolver` (Benchmark.camera or Embodiment.camera) makes of a command's
    camera options; a value out of range names its option."""
    with camera_option_errors(camera):
        return resolver(**camera, **settings)


@contextlib.contextmanager
def camera_option_errors(camera: dict):
    """A CameraFieldError of a field the command's camera options set, as a one-line error
    naming the option (--hfov: camera habitat: hfov_deg=200.0 must be in 1..170 deg)."""
    from rimbench.sim.camera import CameraFieldError

    try:
        yield
    except CameraFieldError as exc:
        if exc.field not in camera:
            raise
        keys = ("depth_min", "depth_max") if exc.field == "depth_range" else (exc.field,)
        options = [option for option, (key, _, _) in CAMERA_OPTIONS.items() if key in keys]
        raise RimbenchError(f"{'/'.join(options)}: {exc}") from None


@click.group()
@click.version_option(package_name="rimbench")
def main():
    """rimbench: object-goal navigation benchmark on MuJoCo (TIAGo++, RIM and baselines)."""


@main.group()
def robot():
    """Robot descriptions shipped with rimbench."""


@robot.command("list")
@user_errors
def robot_list():
    """List the shipped embodiments."""
    from rimbench.robots.embodiment import embodiment_names, get_embodiment

    for name in embodiment_names():
        embodiment = get_embodiment(name)
        click.echo(f"{name:15s} radius {embodiment.radius:.2f} m  {embodiment.description}")


@robot.command("show")
@click.argument("name")
@camera_options
@click.option("--out", type=click.Path(dir_okay=False), default="view.png", show_default=True,
              help="PNG with the camera's RGB, its depth and a third-person view")
@user_errors
def robot_show(name, out, camera):
    """Render what robot NAME's camera sees and the robot itself, in an empty room."""
    from rimbench.robots.embodiment import get_embodiment
    from rimbench.sim.views import robot_view_sheet

    embodiment = get_embodiment(name)
    spec = resolve_camera_options(embodiment.camera, camera)
    summary = robot_view_sheet(embodiment, spec, Path(out))
    click.echo(summary)


@main.group()
def scenes():
    """Procedural houses and imported scenes."""


@scenes.command("generate")
@click.option("--split", default="val", show_default=True, help="scene split (scenes/splits.toml)")
@user_errors
def scenes_generate(split):
    """Build and cache every house of a split; print per-category object counts."""
    from tqdm import tqdm

    from rimbench.scenes.categories import MP3D_CATEGORIES
    from rimbench.scenes.house import load_house
    from rimbench.scenes.splits import split_seeds

    counts = dict.fromkeys(MP3D_CATEGORIES, 0)
    for seed in tqdm(split_seeds(split), desc=f"houses ({split})", unit="house"):
        for obj in load_house(seed).objects:
            if obj.category is not None:
                counts[obj.category] += 1
    click.echo(f"{split}: objects per category")
    for category, count in sorted(counts.items(), key=lambda kv: -kv[1]):
        click.echo(f"  {category:18s} {count}")
    missing = [c for c, n in counts.items() if n == 0]
    if missing:
        click.echo(f"  missing: {', '.join(missing)}")


@scenes.command("show")
@click.argument("scene")
@click.option("--robot", "robot_name", default="tiago_dual", show_default=True)
@camera_options
@click.option("--views", default=3, show_default=True, help="robot-camera views of objects")
@click.option("--out", type=click.Path(dir_okay=False), default="map.png", show_default=True)
@user_errors
def scenes_show(scene, robot_name, views, out, camera):
    """Draw a house's top-down map and a few robot-camera views.

    SCENE is a procedural house's seed (7) or a scene id (an imported scan's import/NAME-HASH,
    as `scenes import` prints it)."""
    from rimbench.robots.embodiment import get_embodiment
    from rimbench.sim.views import house_sheet

    check_writable(out, kind="file", what="image")   # before the house is built
    embodiment = get_embodiment(robot_name)
    # views at 320x240 unless a size is asked for
    size = None if "width" in camera or "height" in camera else (320, 240)
    spec = resolve_camera_options(embodiment.camera, camera, size=size)
    click.echo(house_sheet(_house(scene), embodiment, spec, Path(out), views=views))


def _house(scene: str):
    """A house by seed ("7") or by scene id."""
    from rimbench.scenes.house import house_for_scene, load_house

    return load_house(int(scene)) if scene.isdigit() else house_for_scene(scene)


@scenes.command("import")
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("--labels", required=True, type=click.Path(dir_okay=False),
              help="JSON with per-object labels (see rimbench.scenes.importer)")
@click.option("--scene-id", default=None, help="scene id (default: import/NAME-HASH)")
@click.option("--max-memory-gb", type=click.FloatRange(min=0, min_open=True), default=4.0,
              show_default=True, help="refuse a scan whose estimated peak memory (GB) is larger")
@user_errors
def scenes_import(mesh, labels, scene_id, max_memory_gb):
    """Turn a static indoor mesh (GLB/OBJ/PLY) with object labels into a rimbench scene."""
    from rimbench.resources import cache_dir
    from rimbench.scenes.house import house_dir, save_house
    from rimbench.scenes.importer import import_scene

    cache_dir()   # refuses an unwritable cache before the import's work
    house = import_scene(mesh, labels, scene_id=scene_id, max_memory_gb=max_memory_gb)
    directory = house_dir(house.scene_id)
    save_house(house, directory)
    click.echo(f"{house.scene_id}: {len(house.objects)} labelled objects, {len(house.rooms)} "
               f"rooms, saved in {directory}")


@main.group()
def episodes():
    """ObjectNav episode sets."""


@episodes.command("generate")
@click.option("--benchmark", "benchmark_name", default="objectnav-tiago", show_default=True)
@click.option("--split", default="val", show_default=True)
@click.option("--houses", type=int, default=None, help="only the first N houses of the split")
@click.option("--per-house", type=int, default=None, help="episodes per house (default: the benchmark's)")
@click.option("--scene", "scene_ids", multiple=True,
              help="sample in this scene instead of the split's houses (an imported scan's "
                   "import/NAME-HASH, or a house seed); repeatable; needs --out")
@click.option("--out", type=click.Path(dir_okay=False), default=None,
              help="episode file (default: the benchmark's file for the split)")
@user_errors
def episodes_generate(benchmark_name, split, houses, per_house, scene_ids, out):
    """Sample a split's episodes: starts, goals and view points, in Habitat's layout.

    With --scene, the episodes of an imported scan: evaluate them with
    `rimbench run --episode-file FILE --split SPLIT`."""
    from rimbench.scenes.splits import split_seeds
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.episodes import generate_episode_set

    benchmark = get_benchmark(benchmark_name)
    if scene_ids and (houses or not out):
        raise RimbenchError("--scene samples the named scenes into a file of your own: give "
                            "--out FILE (and no --houses)")
    seeds = list(split_seeds(split))[:houses] if houses else None
    if scene_ids:
        seeds = [int(s) if s.isdigit() else s for s in scene_ids]
    path = Path(out) if out else benchmark.episode_file(split)
    if path is None:
        raise RimbenchError(f"benchmark {benchmark.name} has no episode file for split "
                            f"'{split}'; give --out FILE")
    check_writable(path, kind="file", what="episode file")
    episode_set = generate_episode_set(benchmark, split, seeds=seeds, per_house=per_house)
    episode_set.save(path)
    counts: dict[str, int] = {}
    for episode in episode_set.episodes:
        counts[episode.object_category] = counts.get(episode.object_category, 0) + 1
    distances = sorted(e.info["geodesic_distance"] for e in episode_set.episodes)
    click.echo(f"wrote {path}: {len(episode_set.episodes)} episodes in "
               f"{len(episode_set.scene_hashes)} houses, geodesic start distance median "
               f"{distances[len(distances) // 2]:.1f} m (max {distances[-1]:.1f} m)")
    click.echo("  " + ", ".join(f"{c} {n}" for c, n in sorted(counts.items(), key=lambda kv: -kv[1])))


@episodes.command("check")
@click.option("--benchmark", "benchmark_name", default="objectnav-tiago", show_default=True)
@click.option("--split", default="val", show_default=True)
@click.option("--houses", type=int, default=None, help="only the first N houses of the split")
@click.option("--full", is_flag=True, help="also sample the split again and compare the whole file")
@user_errors
def episodes_check(benchmark_name, split, houses, full):
    """Build a split's houses from their seeds and compare them with its episode file.

    Exit status 1 when a content hash or a geodesic distance differs: this machine's libraries
    do not build the houses the episodes were made for. Run it with a fresh RIMBENCH_CACHE."""
    from rimbench.resources import library_versions
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.episodes import EpisodeSet, check_episode_set

    benchmark = get_benchmark(benchmark_name)
    path = benchmark.episode_file(split)
    if path is None:
        raise RimbenchError(f"benchmark {benchmark.name} has no episode file for split '{split}'")
    scenes = sorted(EpisodeSet.load(path).scene_hashes)[:houses] if houses else None
    problems = check_episode_set(benchmark, split, scenes=scenes, full=full, progress=True)
    for line in problems:
        click.echo(line)
    checked = len(scenes) if scenes else "all"
    if problems:
        click.echo(f"{benchmark.name}/{split}: {len(problems)} differences in {checked} houses "
                   f"with {library_versions()}", err=True)
        raise SystemExit(1)
    click.echo(f"{benchmark.name}/{split}: {checked} houses match {path.name} "
               f"({library_versions()})")


@main.command()
@click.option("--policy", required=True, help="random, oracle, fbe, rim, gru, episodic or module:Class")
@click.option("--benchmark", "benchmark_name", default="objectnav-tiago", show_default=True)
@click.option("--split", default="val", show_default=True)
@click.option("--episodes", "episode_count", type=int, default=None,
              help="only the first N episodes of the split")
@click.option("--workers", type=int, default=None,
              help="parallel envs (default 1); with --backend ray, Ray actors (default: one "
                   "per CPU of the cluster)")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="ray: run the episodes on a Ray cluster (pip install rimbench[ray]); this "
                   "process still writes the results folder")
@click.option("--address", default=None,
              help="--backend ray: the cluster ('auto': the one `ray start` began here; default: "
                   "RAY_ADDRESS, else a local cluster)")
@click.option("--shard", default=None, metavar="I/N",
              help="run only the I-th of N contiguous blocks of the episodes (0-based); join the "
                   "shards' folders with `rimbench merge`")
@click.option("--policy-in-workers/--policy-in-main", default=None,
              help="with --workers: a copy of the policy in each worker, or one batched policy "
                   "here (default: in the workers for fbe, random and oracle, here for learned "
                   "policies; on a CPU the workers are faster for those too)")
@camera_options
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="results folder (default results/BENCHMARK-SPLIT-POLICY-sSEED)")
@click.option("--episode-file", type=click.Path(dir_okay=False), default=None,
              help="episodes to use instead of the benchmark's own")
@click.option("--plots", type=int, default=4, show_default=True, help="trajectory plots to draw")
@click.option("--video", is_flag=True, help="also write MP4s of the camera beside the map")
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help="rim/gru/episodic: a trained checkpoint instead of the shipped one")
@click.option("--lidar-guard", type=float, default=None,
              help="rim/gru/episodic on a robot with a lidar: no move_forward while it sees an "
                   "obstacle in the path closer than this (m; default 0.5, 0 = off)")
@click.option("--stop-threshold", type=float, default=None,
              help="rim/gru/episodic: take the argmax stop only when its probability is at "
                   "least this (default 0: plain argmax)")
@click.option("--stop-gate", type=float, default=None,
              help="rim/gru/episodic trained with --goal-detector: take the argmax stop only "
                   "while the detector gives P(goal in view) at least this (default 0: off)")
@click.option("--stop-area", type=float, default=None,
              help="rim/gru/episodic trained with --goal-detector: take the argmax stop only "
                   "while the detector puts the goal's pixel fraction at least this (a near goal "
                   "fills more of the frame; default 0: off)")
@click.option("--stop-near", type=float, default=None, metavar="M",
              help="rim/gru/episodic trained on goal cells: take the argmax stop only while a "
                   "cell showing the goal has a median depth of at most M metres (default 0: off)")
@click.option("--sample/--argmax", default=None,
              help="rim/gru/episodic: draw each move from the policy's distribution (as Habitat-web's "
                   "evaluation does; stop stays the argmax's; seeded per episode), or take the argmax "
                   "(the paper's). Default: what the checkpoint recommends, else argmax")
@click.option("--sample-stop/--argmax-stop", default=None,
              help="with --sample: draw the stop too wherever it is allowed (with a stop gate: "
                   "while the detector sees the goal), or take it only as the argmax. Default: "
                   "what the checkpoint recommends, else argmax")
@click.option("--no-reversal/--allow-reversal", default=None,
              help="rim/gru/episodic: never undo a turn (the opposite turn waits for a forward "
                   "move), or allow it (the paper's). Default: what the checkpoint recommends, else allow")
@click.option("--oracle-stop", is_flag=True,
              help="diagnostic: withhold the policy's own stop and stop for it the first step "
                   "within the success region (rim, gru, episodic, random)")
@click.option("--camera-mismatch", type=click.Choice(["refuse", "warn"]), default="refuse",
              show_default=True,
              help="a checkpoint evaluated under another camera than its training camera: "
                   "refuse, or run it anyway with a warning, recorded in run.json")
@click.option("--base", type=click.Choice(["teleport", "velocity"]), default=None,
              help="how actions move the robot: teleported steps or the physics-driven velocity "
                   "base (docs/velocity-base.md); default: the benchmark's")
@user_errors
def run(policy, benchmark_name, split, episode_count, workers, backend, address, shard,
        policy_in_workers, seed, out,
        episode_file, plots, video, checkpoint, lidar_guard, stop_threshold, stop_gate, stop_area,
        stop_near, sample, sample_stop, no_reversal, oracle_stop, camera_mismatch, base, camera):
    """Evaluate a policy on a benchmark split; resumable, writes results and a summary."""
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.evaluation import evaluate

    benchmark = get_benchmark(benchmark_name)
    if base is not None:
        benchmark = dataclasses.replace(benchmark, base=base)
    resolve_camera_options(benchmark.camera, camera)   # a bad option is refused here, by its name
    policy_kwargs = {k: v for k, v in (("checkpoint", checkpoint), ("lidar_guard", lidar_guard),
                                       ("stop_threshold", stop_threshold),
                                       ("stop_gate", stop_gate), ("stop_area", stop_area),
                                       ("stop_near", stop_near), ("sample", sample),
                                       ("sample_stop", sample_stop), ("no_reversal", no_reversal))
                   if v is not None}
    summary = evaluate(policy, benchmark=benchmark, split=split, episodes=episode_count,
                       workers=workers if workers is not None or backend == "ray" else 1,
                       camera=camera or None, seed=seed, out=out,
                       episode_file=episode_file, plots=plots, video=video,
                       oracle_stop=oracle_stop, policy_kwargs=policy_kwargs or None,
                       camera_mismatch=camera_mismatch, backend=backend, address=address,
                       shard=shard, policy_in_workers=policy_in_workers)
    overall = summary["overall"]
    click.echo(" ".join(f"{k} {overall[k]['mean']:.3f} [{overall[k]['ci_low']:.3f}, "
                        f"{overall[k]['ci_high']:.3f}]" for k in ("success", "spl", "soft_spl")))


@main.command("leaderboard")
@click.argument("result_dirs", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option("--out", type=click.Path(file_okay=False), default=".", show_default=True,
              help="where leaderboard.md, .csv and .html go")
@click.option("--first", type=int, default=None,
              help="rank every run on the split's first N episodes (runs of different lengths)")
@user_errors
def leaderboard_command(result_dirs, out, first):
    """Rank result folders of one benchmark and episode set into Markdown, CSV and HTML."""
    from rimbench.tasks.leaderboard import leaderboard

    click.echo(leaderboard(list(result_dirs), out=out, first=first))


@main.command("merge")
@click.argument("out", type=click.Path(file_okay=False))
@click.argument("shard_dirs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--allow-missing", is_flag=True,
              help="merge even when shards or episodes are missing (the folder is marked partial, "
                   "and the leaderboard refuses it)")
@user_errors
def merge_command(out, shard_dirs, allow_missing):
    """Join the results folders of one run's shards (run --shard I/N) into OUT."""
    from rimbench.tasks.distributed import merge_shards

    summary = merge_shards(out, list(shard_dirs), allow_missing=allow_missing)
    overall = summary["overall"]
    click.echo(f"{out}: {summary['episodes']} episodes from {len(shard_dirs)} shards; "
               + " ".join(f"{k} {overall[k]['mean']:.3f}" for k in ("success", "spl")))


@main.command("compare")
@click.argument("run_a")
@click.argument("run_b")
@click.option("--boot", type=int, default=2000, show_default=True, help="bootstrap resamples")
@user_errors
def compare_command(run_a, run_b, boot):
    """Paired difference A - B per metric with a 95% CI clustered by house.

    RUN_A and RUN_B are run folders, or comma-separated folders of one policy's training
    seeds (each episode is averaged over them first)."""
    from rimbench.tasks.compare import compare

    if boot < 1:
        raise RimbenchError(f"--boot {boot}: a positive number of resamples")
    click.echo(compare(run_a.split(","), run_b.split(","), n_boot=boot))


def cell_options(command):
    """--cells / --cell-head: goal cells in the demo shards (rimbench.policies.cells)."""
    command = click.option("--cell-head", default=None, type=click.Path(dir_okay=False),
                           help="with --cells: this cell head file (default: the shipped one)")(command)
    return click.option("--cells", is_flag=True,
                        help="add the goal cells (where each category is in the frame, per-cell "
                             "depth) for --goal-cells models")(command)


def cell_head_spec(cells: bool, cell_head: str | None) -> str | None:
    """The demo functions' `cells` argument: None (no cells) or a head file ("" the shipped one)."""
    if cell_head and not cells:
        raise RimbenchError("--cell-head needs --cells")
    return (cell_head or "") if cells else None


@main.group()
def demos():
    """Expert demonstrations for behaviour cloning."""


@demos.command("collect")
@click.option("--benchmark", "benchmark_name", default="objectnav-tiago", show_default=True)
@click.option("--split", default="train", show_default=True)
@click.option("--episodes", type=int, default=600, show_default=True)
@click.option("--expert", type=click.Choice(["shortest", "explore"]), default="explore", show_default=True)
@click.option("--workers", type=int, default=None,
              help="houses collected at once (default 1; with --backend ray, one per cluster CPU)")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="ray: collect the houses as Ray tasks on a cluster (pip install rimbench[ray])")
@click.option("--address", default=None,
              help="--backend ray: the cluster ('auto': the one `ray start` began here)")
@click.option("--per-house", type=int, default=10, show_default=True, help="episodes per house")
@click.option("--encoder", default="small-cnn", show_default=True,
              help="frozen encoder: small-cnn, FILE.safetensors or clip-rn50:WEIGHTS")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--perturb", type=float, default=0.0, show_default=True,
              help="DART noise: probability that a step runs another move/turn than the expert's "
                   "(labels stay the expert's)")
@click.option("--face-goal/--no-face-goal", default=True, show_default=True,
              help="the expert turns to the goal before its stop, so the stop is seen")
@click.option("--inside-steps", type=int, default=0, show_default=True,
              help="forward steps the expert walks on inside the success region before it stops "
                   "(while they stay inside), so demo stops are not on the region's edge")
@click.option("--learner", type=click.Path(dir_okay=False), default=None,
              help="DAgger: this checkpoint drives and the expert labels every step")
@click.option("--learner-inference", default=None, metavar="RULES",
              help="DAgger: the inference rules the learner drives with, e.g. "
                   "'sample,stop_gate=0.5' (default: the checkpoint's own)")
@click.option("--expert-share", type=float, default=0.0, show_default=True,
              help="DAgger: share of the learner's free steps run by the expert instead")
@click.option("--skip-houses", type=int, default=0, show_default=True,
              help="start at the split's house of this number (DAgger rounds on houses that "
                   "earlier demos did not use)")
@click.option("--shard", default=None, metavar="I/N",
              help="collect only the I-th of N parts of the houses (a Slurm array's task), into "
                   "its own --out; train on the parts together with `train --demos A,B,...`")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="demo folder (default demos/BENCHMARK-SPLIT-EXPERT)")
@cell_options
@camera_options
@user_errors
def demos_collect(benchmark_name, split, episodes, expert, workers, backend, address, per_house,
                  encoder, seed, perturb, face_goal, inside_steps, learner, learner_inference,
                  expert_share, skip_houses, shard, out, cells, cell_head, camera):
    """Collect expert demonstrations (resumable: re-run the same command to continue).

    The camera is the benchmark's unless camera options say otherwise; it is recorded in
    the folder's manifest and, through it, in every checkpoint trained on the demos."""
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.training.demos import collect_demos, demo_summary

    resolve_camera_options(get_benchmark(benchmark_name).camera, camera)   # names a bad option
    out = out or f"demos/{benchmark_name}-{split}-{expert}"
    demo_set = collect_demos(out, benchmark=benchmark_name, split=split, episodes=episodes,
                             expert=expert, per_house=per_house, encoder=encoder,
                             workers=workers if workers is not None or backend == "ray" else 1,
                             backend=backend, address=address,
                             seed=seed, perturb=perturb, face_goal=face_goal,
                             inside_steps=inside_steps, learner=learner, expert_share=expert_share,
                             learner_rules=(parse_inference_rules(learner_inference, "--learner-inference")
                                            if learner_inference else None),
                             skip_houses=skip_houses, camera=camera or None, shard=shard,
                             cells=cell_head_spec(cells, cell_head),
                             command="rimbench " + shlex.join(sys.argv[1:]))
    click.echo(f"{out}: {demo_summary(demo_set)}")


@demos.command("refeature")
@click.argument("source", type=click.Path(file_okay=False))
@click.option("--encoder", default="small-cnn", show_default=True,
              help="frozen encoder: small-cnn, FILE.safetensors or clip-rn50:WEIGHTS")
@click.option("--workers", type=int, default=1, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the redrawn depth noise")
@click.option("--out", type=click.Path(file_okay=False), required=True, help="new demo folder")
@cell_options
@camera_options
@user_errors
def demos_refeature(source, encoder, workers, seed, out, cells, cell_head, camera):
    """Copy demo folder SOURCE with another encoder's features (re-rendered at the recorded
    poses; resumable).

    Camera options change SOURCE's recorded camera (--camera PRESET: that preset at SOURCE's
    image size); each step's tilt keeps its offset from the camera's own tilt."""
    from rimbench.training.demos import demo_summary, refeature_demos

    with camera_option_errors(camera):
        demo_set = refeature_demos(source, out, encoder=encoder, workers=workers, seed=seed,
                                   camera=camera or None, cells=cell_head_spec(cells, cell_head),
                                   command="rimbench " + shlex.join(sys.argv[1:]))
    click.echo(f"{out}: {demo_summary(demo_set)}")


@main.group()
def encoders():
    """Frozen visual encoders."""


@encoders.command("pretrain")
@click.option("--benchmark", "benchmark_name", default="objectnav-tiago", show_default=True,
              help="benchmark whose robot and camera render the frames")
@click.option("--houses", type=int, default=100, show_default=True,
              help="the first N houses of the train split")
@click.option("--frames", type=int, default=40000, show_default=True,
              help="frames in total (about 4 GB in memory at 40,000)")
@click.option("--epochs", type=int, default=12, show_default=True)
@click.option("--batch", type=int, default=64, show_default=True)
@click.option("--lr", type=float, default=1e-3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--near-prob", type=float, default=0.3, show_default=True,
              help="share of frames in a labelled object's view region, facing it")
@click.option("--near-head/--no-near-head", default=True, show_default=True,
              help="train the 'near' target (present and within 1 m); --near-prob 0 "
                   "--no-near-head is the recipe before it")
@click.option("--threads", type=int, default=1, show_default=True, help="torch CPU threads")
@click.option("--out", type=click.Path(dir_okay=False), default="baselines/encoders/small-cnn.safetensors",
              show_default=True, help="encoder file to write (safetensors)")
@user_errors
def encoders_pretrain(benchmark_name, houses, frames, epochs, batch, lr, seed, near_prob, near_head,
                      threads, out):
    """Pretrain the small-CNN RGB-D encoder on frames of train-split houses, then freeze it."""
    import torch   # lazy, as every command's imports: the CLI starts without torch or mujoco

    from rimbench.policies.encoders import SmallCNNEncoder
    from rimbench.training.pretrain import pretrain_small_encoder

    if threads < 1:
        raise RimbenchError(f"--threads={threads}: must be >= 1")
    torch.set_num_threads(threads)
    path = pretrain_small_encoder(out, benchmark=benchmark_name, houses=houses, frames=frames,
                                  epochs=epochs, batch=batch, lr=lr, seed=seed,
                                  near_prob=near_prob, near_head=near_head,
                                  provenance={"command": "rimbench " + shlex.join(sys.argv[1:])})
    encoder = SmallCNNEncoder.load(path)
    val = encoder.provenance.get("val_metrics", {})
    ap = val.get("rgb_presence_map")
    click.echo(f"wrote {path}: small-cnn {encoder.rgb_dim}+{encoder.depth_dim} features, "
               f"fingerprint {encoder.fingerprint}, val loss {val.get('loss')}, "
               f"RGB presence mAP {ap if ap is None else round(ap, 3)}, near mAP "
               f"{val.get('near_map') if val.get('near_map') is None else round(val['near_map'], 3)}")


@encoders.command("pretrain-cells")
@click.option("--benchmark", "benchmark_name", default="objectnav-habitat", show_default=True,
              help="benchmark whose robot and camera render the frames")
@click.option("--houses", type=int, default=100, show_default=True,
              help="the first N houses of the train split")
@click.option("--frames", type=int, default=40000, show_default=True)
@click.option("--epochs", type=int, default=10, show_default=True)
@click.option("--batch", type=int, default=256, show_default=True)
@click.option("--lr", type=float, default=1e-3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--encoder", default=None, help="small-cnn encoder file (default: the shipped one)")
@click.option("--threads", type=int, default=1, show_default=True, help="torch CPU threads")
@click.option("--out", type=click.Path(dir_okay=False),
              default="baselines/encoders/small-cnn-cells.safetensors", show_default=True,
              help="cell head file to write (safetensors)")
@click.option("--mid-level", is_flag=True,
              help="also read the towers' maps at twice the grid's size (space to depth)")
@user_errors
def encoders_pretrain_cells(benchmark_name, houses, frames, epochs, batch, lr, seed, encoder,
                            threads, out, mid_level):
    """Train the goal-cell head (where in the frame each category is) on a frozen encoder."""
    import torch

    from rimbench.training.pretrain import pretrain_cell_head

    if threads < 1:
        raise RimbenchError(f"--threads={threads}: must be >= 1")
    torch.set_num_threads(threads)
    path = pretrain_cell_head(out, benchmark=benchmark_name, houses=houses, frames=frames,
                              epochs=epochs, batch=batch, lr=lr, seed=seed, encoder=encoder,
                              levels=("final", "mid") if mid_level else ("final",),
                              provenance={"command": "rimbench " + shlex.join(sys.argv[1:])})
    click.echo(f"wrote {path}")


@main.command("train")
# the model kinds of rimbench.policies.registry (spelled out: that import costs the CLI's
# startup a second; tests/test_cli.py checks they agree)
@click.option("--policy", type=click.Choice(["rim", "gru", "episodic"]), default=None,
              help="the model to train (required; with --finetune: the checkpoint's)")
@click.option("--config", "config_name", default="cpu-small", show_default=True,
              help="training config: cpu-small, paper or tiny")
@click.option("--demos", "demo_dir", default="demos/objectnav-tiago-train-explore-dart", show_default=True,
              help="demo folder, or several comma-separated (demos and DAgger rounds)")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="run folder (default runs/POLICY-CONFIG)")
@click.option("--resume", is_flag=True, help="continue the run in --out")
@click.option("--epochs", type=int, default=None, help="override the config's epochs")
@click.option("--window", type=int, default=None,
              help="override the config's TBPTT window (steps per gradient; cpu-small 64, paper 200)")
@click.option("--map-size", type=int, default=None, help="rim: h = w of the implicit map")
@click.option("--no-map-positions", is_flag=True, help="rim: no cell positions in attention")
@click.option("--no-agent-pose", is_flag=True, help="no gps/compass input")
@click.option("--goal-film", is_flag=True,
              help="beyond the paper: the goal scales and shifts the visual features (FiLM)")
@click.option("--goal-detector", is_flag=True,
              help="beyond the paper: a per-category detector on the frozen features, trained on "
                   "the demos' presence/area targets, feeds the goal's scores into o_t")
@click.option("--visit-map", is_flag=True,
              help="beyond the paper: an egocentric grid of how often the cells around were "
                   "visited, from the poses alone, in o_t (rimbench.policies.visits)")
@click.option("--detector-source", type=click.Choice(["learned", "ground-truth"]), default="learned",
              show_default=True,
              help="with --goal-detector: its scores from the frozen features, or from the env's "
                   "semantic frame (privileged, like FBE: an upper bound for goal perception)")
@click.option("--goal-cells", type=click.Choice(["learned", "ground-truth"]), default=None,
              help="beyond the paper: where in the frame the goal is and how far (4 x 5 cells), "
                   "from the cell head or the env's semantic frame (privileged); needs demos "
                   "refeatured with --cells")
@click.option("--aux", default="all", show_default=True,
              help="rim auxiliary tasks: all, none or a comma list of visual,map,semantic")
@click.option("--no-prev-action", is_flag=True,
              help="ablation: no previous action in o_t (against a policy that copies its last action)")
@click.option("--goal-swap", type=float, default=0.0, show_default=True,
              help="weight of a loss against stopping at the demos' stops under another goal "
                   "(0: off, the paper's losses)")
@click.option("--blind", type=click.Choice(["keep", "mask", "drop"]), default="keep", show_default=True,
              help="explore demos that walk to a goal their camera never showed (a blind "
                   "handover): keep them, mask their action loss from the handover on, or drop them")
@click.option("--prev-action", "prev_action_source", type=click.Choice(["executed", "intended"]),
              default="executed", show_default=True,
              help="the previous-action input of the expert's demos: the action that ran (the "
                   "paper's), or the expert's label, undoing DART's perturbations")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--threads", type=int, default=None, help="torch CPU threads (default 1)")
@click.option("--export", type=click.Path(dir_okay=False), default=None,
              help="also write the best checkpoint here as an inference model in float16 (how baselines/ ships them)")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True,
              help="where to train: auto takes CUDA when torch sees a GPU (docs/scale-out.md)")
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="auto",
              show_default=True, help="on CUDA: autocast to bf16 (auto, where the GPU has it) or fp16 "
                                      "with a GradScaler; fp32 on the CPU")
@click.option("--batch", type=int, default=None,
              help="episodes per batch per process (under torchrun the global batch is processes x batch)")
@click.option("--export-inference", default=None, metavar="RULES",
              help="with --export: the inference rules the export recommends to `run`, e.g. "
                   "'sample,stop_gate=0.5' (rules: sample, sample_stop, no_reversal, stop_gate, "
                   "stop_area, stop_near, stop_threshold, lidar_guard)")
@click.option("--finetune", "finetune_from", type=click.Path(dir_okay=False), default=None,
              metavar="CKPT",
              help="fine-tune this checkpoint (its model and config) on --demos: a demo folder "
                   "or a folder of robot recordings (docs/finetune.md)")
@click.option("--iterations", type=int, default=None,
              help="with --finetune: batches of --batch episodes (default 120, batch 32: the paper's)")
@click.option("--lr", type=float, default=None, help="with --finetune: peak learning rate (default 1e-4)")
@click.option("--freeze", default=None, metavar="PREFIXES",
              help="with --finetune: comma list of parameter-name prefixes left untrained, "
                   "e.g. encoder.rgb,encoder.depth")
@user_errors
def train_command(policy, config_name, demo_dir, out, resume, epochs, window, map_size, no_map_positions,
                  no_agent_pose, goal_film, goal_detector, visit_map, detector_source, goal_cells, aux,
                  no_prev_action, goal_swap, blind, prev_action_source, seed, threads, device, precision, batch, export,
                  export_inference, finetune_from, iterations, lr, freeze):
    """Behaviour-clone a policy on a demo folder (checkpoints, CSV + TensorBoard logs), or
    fine-tune a checkpoint on a few demos or robot recordings (--finetune)."""
    from rimbench.training.trainer import train

    if finetune_from is None and (iterations is not None or lr is not None or freeze is not None):
        raise RimbenchError("--iterations, --lr and --freeze go with --finetune CKPT")
    if finetune_from is not None:
        architecture = {"--config": config_name != "cpu-small", "--epochs": epochs is not None,
                        "--window": window is not None, "--map-size": map_size is not None,
                        "--no-map-positions": no_map_positions,
                        "--no-agent-pose": no_agent_pose, "--goal-film": goal_film,
                        "--goal-detector": goal_detector, "--visit-map": visit_map, "--aux": aux != "all",
                        "--detector-source": detector_source != "learned",
                        "--goal-cells": goal_cells is not None,
                        "--no-prev-action": no_prev_action}
        given = [name for name, on in architecture.items() if on]
        if given:
            raise RimbenchError(f"--finetune takes the checkpoint's model and config; drop "
                                f"{', '.join(given)}")
        _finetune_command(finetune_from, policy, demo_dir, out, resume, goal_swap, blind, seed,
                          threads, device, precision, batch, iterations, lr, freeze, export,
                          export_inference)
        return
    if policy is None:
        raise RimbenchError("--policy is required (rim, gru or episodic), unless --finetune CKPT")
    tasks = {"visual", "map", "semantic"}
    chosen = tasks if aux == "all" else set() if aux == "none" else set(aux.split(","))
    if not chosen <= tasks:
        raise RimbenchError(f"--aux {aux!r}: expected all, none or a comma list of {', '.join(sorted(tasks))}")
    model = {"aux_visual": "visual" in chosen, "aux_map": "map" in chosen,
             "aux_semantic": "semantic" in chosen}
    if map_size is not None:
        model.update(map_h=map_size, map_w=map_size)
    if no_map_positions:
        model["map_positions"] = False
    if no_agent_pose:
        model["agent_pose"] = False
    if goal_film:
        model["goal_film"] = True
    if visit_map:
        model["visit_map"] = True
    if no_prev_action:
        model["prev_action_input"] = False
    if detector_source != "learned" and not goal_detector:
        raise RimbenchError(f"--detector-source {detector_source} needs --goal-detector")
    if goal_detector:
        model.update(goal_detector=True, detector_source=detector_source)
    if goal_cells:
        model.update(goal_cells=True, cell_source=goal_cells)
    if goal_swap < 0:
        raise RimbenchError(f"--goal-swap {goal_swap}: a loss weight, >= 0")
    overrides = {"seed": seed, "goal_swap": goal_swap, "blind": blind, "prev_action": prev_action_source}
    if epochs is not None:
        overrides["epochs"] = epochs
    if window is not None:
        if window < 1:
            raise RimbenchError(f"--window {window}: steps per TBPTT window, >= 1")
        overrides["window"] = window
    if batch is not None:
        if batch < 1:
            raise RimbenchError(f"--batch {batch}: episodes per batch, >= 1")
        overrides["batch"] = batch
    out = out or f"runs/{policy}-{config_name}"
    if export_inference and not export:
        raise RimbenchError("--export-inference needs --export")
    rules = parse_inference_rules(export_inference) if export_inference else None
    if export:
        check_writable(export, kind="file", what="export file")
    best = train(policy, demo_dir, out, config=config_name, model_overrides=model, resume=resume,
                 command="rimbench " + shlex.join(sys.argv[1:]), threads=threads, device=device,
                 precision=precision, **overrides)
    click.echo(f"best checkpoint: {best}")
    if export:
        _export_with_rules(best, export, rules)


def _finetune_command(checkpoint, policy, demo_dir, out, resume, goal_swap, blind, seed, threads,
                      device, precision, batch, iterations, lr, freeze, export, export_inference) -> None:
    """`rimbench train --finetune CKPT`: rimbench.training.finetune.finetune with the options."""
    from rimbench.policies.checkpoint import read_checkpoint_meta
    from rimbench.training.finetune import finetune

    kind = read_checkpoint_meta(checkpoint)["kind"]
    if policy is not None and policy != kind:
        raise RimbenchError(f"--policy {policy}: checkpoint {checkpoint} holds a {kind} model")
    if export_inference and not export:
        raise RimbenchError("--export-inference needs --export")
    rules = parse_inference_rules(export_inference) if export_inference else None
    if export:
        check_writable(export, kind="file", what="export file")
    overrides = {"seed": seed, "goal_swap": goal_swap, "blind": blind}
    if lr is not None:
        overrides["lr"] = lr
    if freeze:
        overrides["freeze"] = tuple(p.strip() for p in freeze.split(",") if p.strip())
    out = out or f"runs/finetune-{Path(checkpoint).stem}"
    tuned = finetune(checkpoint, demo_dir, out, iterations=120 if iterations is None else iterations,
                     batch=32 if batch is None else batch, resume=resume,
                     command="rimbench " + shlex.join(sys.argv[1:]), threads=threads, device=device,
                     precision=precision, **overrides)
    click.echo(f"fine-tuned checkpoint: {tuned}")
    if export:
        _export_with_rules(tuned, export, rules)


def _export_with_rules(checkpoint, export, rules: dict | None) -> None:
    """`train --export F [--export-inference RULES]`: the shipped form of `checkpoint`, with
    the inference rules it recommends to `run`."""
    from rimbench.training.trainer import export_checkpoint

    exported = export_checkpoint(checkpoint, export)
    if rules:
        from rimbench.policies.learned import set_inference_defaults
        set_inference_defaults(exported, **rules)
    click.echo(f"exported: {exported}" + (f" (inference: {rules})" if rules else ""))


def parse_inference_rules(text: str, flag: str = "--export-inference") -> dict:
    """'sample,stop_gate=0.5' -> {"sample": True, "stop_gate": 0.5}; one-line errors naming
    `flag`. The rules and their kinds (switch or number) are LearnedPolicy's defaults'."""
    from rimbench.policies.learned import INFERENCE_DEFAULTS

    rules: dict = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, _, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if name not in INFERENCE_DEFAULTS:
            raise RimbenchError(f"{flag} {item!r}: unknown rule {name!r} ({', '.join(INFERENCE_DEFAULTS)})")
        if isinstance(INFERENCE_DEFAULTS[name], bool):
            if value and value.lower() not in ("true", "false"):
                raise RimbenchError(f"{flag} {item!r}: {name} takes no value (or true/false)")
            rules[name] = value.lower() != "false"
        else:
            try:
                rules[name] = float(value)
            except ValueError:
                raise RimbenchError(f"{flag} {item!r}: {name} needs a number") from None
    return rules


@main.group()
def camera():
    """Camera presets."""


@camera.command("list")
def camera_list():
    """List the camera presets."""
    from rimbench.sim.camera import CAMERA_PRESETS

    for name, spec in CAMERA_PRESETS.items():
        height = f"{spec.height_m:.2f} m" if spec.height_m is not None else "mount"
        click.echo(f"{name:18s} {spec.robot:14s} {spec.width}x{spec.height} "
                   f"{spec.hfov_deg:g}x{spec.vfov:.0f} deg  height {height}  tilt {spec.tilt_deg:g}")


# the robot-side commands live with the policy server (rimbench.deploy); importing them loads
# only click, so `--help` stays fast
from rimbench.deploy.commands import export as export_command, serve as serve_command  # noqa: E402
main.add_command(serve_command)
main.add_command(export_command)
from rimbench.training.study_commands import camera_study as camera_study_command  # noqa: E402
main.add_command(camera_study_command)
main.add_command(camera_study_command, name="study")   # the general name: not only cameras

if __name__ == "__main__":  # pragma: no cover
    main()
