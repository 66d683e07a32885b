#!/usr/bin/env python3
"""Does a set of library versions still build the benchmark that is committed?

    python3 tools/check_drift.py --versions newest   # the early warning (run it weekly)
    python3 tools/check_drift.py --versions oldest   # pyproject's floors, all at once
    python3 tools/check_drift.py --versions locked   # requirements.lock, as setup.sh installs

Makes a fresh virtual environment (kept with --venv DIR), installs torch's CPU build and
then rimbench with the chosen versions (newest: every dependency's newest release, ignoring
rimbench's own ranges, plus manifold3d), and with a fresh RIMBENCH_CACHE (the house cache is
keyed by the generator's source, so a warm one would hide drift) runs:

1. `rimbench episodes check` on the val, test and val-large episode sets of every benchmark:
   each house built from its seed must give the recorded content hash and every episode its
   recorded geodesic start distance (--full: the splits are sampled again and must equal
   the files, view points included);
2. `python -m rimbench.scenes.canonical`: whether the installed manifold3d/trimesh would
   make other canonical meshes than the shipped ones (informative: houses read the shipped
   ones, so this alone does not fail the check);
3. a 5-episode `rimbench run` of fbe and rim on objectnav-tiago val, whose per-episode
   records (timing left out) must equal the committed results' first 5.

Prints the installed versions beside the lock's, what drifted, and exits 1 if anything in
1 or 3 differs. Needs the package registry; takes 15-30 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TORCH = os.environ.get("RIMBENCH_TORCH", "torch==2.13.0")
BENCHMARKS = ("objectnav-tiago", "objectnav-habitat")
SPLITS = ("val", "test", "val-large")
RUN_POLICIES = ("fbe", "rim")
TIMING = {"wall_time_s"}


def sh(cmd: list[str], env: dict | None = None, check: bool = True) -> subprocess.CompletedProcess:
    print("+", " ".join(cmd), flush=True)
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if check and out.returncode:
        sys.exit(f"check_drift: failed ({out.returncode}): {' '.join(cmd)}\n{out.stdout[-3000:]}{out.stderr[-3000:]}")
    return out


def dependencies() -> list[tuple[str, str]]:
    """(name, requirement) of pyproject's dependencies and its 'test' and 'assets' extras."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = project["dependencies"] + project["optional-dependencies"]["test"] + \
        project["optional-dependencies"]["assets"]
    out = []
    for req in reqs:
        if ";" in req and "python_version < '3.11'" in req and sys.version_info >= (3, 11):
            continue
        name = re.match(r"[A-Za-z0-9_.-]+", req).group(0)
        if name != "torch":
            out.append((name, req))
    return out


def canonical(name: str) -> str:
    """A distribution name as PEP 503 compares them (svg.path == svg-path)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def locked() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==([^\s;\\]+)", line)
        if m:
            pins[canonical(m.group(1))] = m.group(2)
    return pins


def install(venv: Path, versions: str) -> None:
    sh([sys.executable, "-m", "venv", str(venv)])
    pip = [str(venv / "bin" / "python"), "-m", "pip", "--disable-pip-version-check", "-q"]
    sh(pip + ["install", TORCH])
    if versions == "locked":
        sh(pip + ["install", "-r", str(ROOT / "requirements.lock")])
        sh(pip + ["install", "--no-deps", str(ROOT)])
    elif versions == "newest":
        sh(pip + ["install", "--upgrade"] + [name for name, _ in dependencies()])
        sh(pip + ["install", "--no-deps", str(ROOT)])
    else:  # oldest: every floor at once
        floors = []
        for name, req in dependencies():
            m = re.search(r">=\s*([^,;\s]+)", req)
            floors.append(f"{name}=={m.group(1)}" if m else name)
        sh(pip + ["install"] + floors)
        sh(pip + ["install", "--no-deps", str(ROOT)])


def installed(venv: Path) -> dict[str, str]:
    out = sh([str(venv / "bin" / "python"), "-m", "pip", "list", "--format", "json"])
    return {canonical(p["name"]): p["version"] for p in json.loads(out.stdout)}


def compare_run(venv: Path, env: dict, policy: str, episodes: int, work: Path) -> list[str]:
    out = work / f"run-{policy}"
    run = sh([str(venv / "bin" / "rimbench"), "run", "--policy", policy, "--episodes", str(episodes),
              "--plots", "0", "--out", str(out)], env=env, check=False)
    if run.returncode:
        return [f"run {policy}: " + (run.stderr.strip().splitlines() or ["failed"])[-1]]
    committed = ROOT / "baselines" / "results" / "objectnav-tiago" / policy / "episodes.jsonl"
    want = [json.loads(line) for line in committed.read_text().splitlines()[:episodes]]
    got = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    problems = []
    for a, b in zip(want, got):
        for key in sorted((set(a) | set(b)) - TIMING):
            if a.get(key) != b.get(key):
                problems.append(f"run {policy}: episode {a['episode_id']} '{key}' differs "
                                f"from {committed.relative_to(ROOT)}")
                break
    return problems


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--versions", choices=("newest", "oldest", "locked"), default="newest")
    parser.add_argument("--venv", type=Path, help="keep the environment here (default: a temporary one)")
    parser.add_argument("--full", action="store_true", help="sample every split again (slower)")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="rimbench-drift-") as tmp:
        work = Path(tmp)
        venv = args.venv or work / "venv"
        if not (venv / "bin" / "rimbench").exists():
            install(venv, args.versions)
        env = {**os.environ, "RIMBENCH_CACHE": str(work / "cache"), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        env.pop("PYTHONPATH", None)
        versions, lock = installed(venv), locked()
        print(f"\n{'library':24} {'requirements.lock':>18} {'installed':>14}")
        for name in sorted(lock):
            mark = "" if versions.get(name) == lock[name] else "  <- drift"
            print(f"{name:24} {lock[name]:>18} {versions.get(name, '-'):>14}{mark}")
        problems: list[str] = []
        rimbench = str(venv / "bin" / "rimbench")
        for benchmark in BENCHMARKS:
            for split in SPLITS:
                cmd = [rimbench, "episodes", "check", "--benchmark", benchmark, "--split", split]
                out = sh(cmd + (["--full"] if args.full else []), env=env, check=False)
                lines = out.stdout.strip().splitlines()
                if out.returncode == 0:
                    print(lines[-1])
                else:
                    print(f"{benchmark}/{split}: {len(lines)} differences")
                    problems += [f"{benchmark}/{split}: {line}" for line in lines] or [out.stderr[-500:]]
        canon = sh([str(venv / "bin" / "python"), "-m", "rimbench.scenes.canonical"], env=env, check=False)
        print("canonical meshes:", (canon.stdout or canon.stderr).strip().splitlines()[-1])
        for policy in RUN_POLICIES:
            problems += compare_run(venv, env, policy, args.episodes, work)
        print(f"\n{args.versions} versions, {time.time() - t0:.0f} s:",
              "no drift" if not problems else f"{len(problems)} differences")
        for line in problems[:40]:
            print("  " + line)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
