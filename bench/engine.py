"""Benchmark: the same per-item workload on the local process pool, an embedded Ray cluster and a
`ray start` cluster on this machine (issue 14).

    .venv/bin/python bench/engine.py [--episodes 200] [--repeats 2]

Workload: build-samples over N synthetic Episodes (one unit of work per Episode: read, cut samples,
write a unit file; then the merge into shards). Each configuration runs in a fresh process, which
reports its start-up (the embedded cluster's `ray.init`; `ray start` is timed from outside) apart from
the run itself. Printed: wall time and samples/s per configuration, the ratio Ray/local at 2 CPUs (target
>= 0.8x once the cluster is up), 1 vs 2 CPUs, and the per-task overhead of Ray against an in-process call,
from a no-op item function. Every run must give the local run's bytes (checked).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PY = sys.executable
RAY = str(Path(sys.executable).parent / "ray")


def _noop(x: int) -> int:
    return x


def child(args: argparse.Namespace) -> None:
    """One measurement in this (fresh) process; prints a JSON line."""
    from pipelines import build_samples
    from socnav_data.engine import run_items, use_engine

    out: dict[str, float] = {"startup_s": 0.0}
    if args.engine == "ray":
        from socnav_data import ray_engine

        t = time.perf_counter()
        ray_engine.connect(args.address, args.cpus)
        out["startup_s"] = time.perf_counter() - t
    use_engine(args.engine, args.address)
    if args.noop:
        items = [(str(i), i) for i in range(args.noop)]
        list(run_items(_noop, items, workers=1, progress=False))  # warm
        t = time.perf_counter()
        res = list(run_items(_noop, items, workers=args.cpus if args.engine == "ray" else 1, progress=False))
        out["noop_s"] = time.perf_counter() - t
        out["noop_items"] = len(res)
    else:
        t = time.perf_counter()
        res = build_samples.run(build_samples.PRESETS["default"], [Path(args.episodes)], Path(args.out), workers=args.cpus,
                                progress=False)
        out["run_s"] = time.perf_counter() - t
        out["samples"] = res.counts["total"]
    print(json.dumps(out))


def _measure(*extra: str) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([PY, __file__, "--child", *extra], capture_output=True, text=True, env=env, cwd=ROOT)
    if res.returncode != 0:
        raise SystemExit(f"child {extra} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "README.md"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2, help="best of this many runs per configuration")
    ap.add_argument("--noop", type=int, default=2000, help="items of the per-task overhead measurement")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--engine", default="local", help=argparse.SUPPRESS)
    ap.add_argument("--address", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cpus", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--episodes-dir", dest="episodes_dir", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        args.episodes = args.episodes_dir
        args.noop = int(os.environ.get("BENCH_NOOP", "0"))
        child(args)
        return 0
    try:
        import ray  # noqa: F401
    except ImportError:
        print("ray is not installed: make setup-ray")
        return 1
    from socnav_data.synthetic import WalkSpec, make_episode

    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-engine-"))
    try:
        eps = tmp / "episodes"
        t = time.perf_counter()
        for i in range(args.episodes):
            make_episode(eps, f"walk_{i:04d}", seed=i, spec=WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0),
                         recording_id=f"rec_{i % 40:02d}")
        print(f"{args.episodes} Episodes made in {time.perf_counter() - t:.1f}s; workload: build-samples (default preset)")

        def best(label: str, *extra: str) -> dict[str, float]:
            runs = []
            for k in range(args.repeats):
                out = tmp / f"{label}-{k}"
                runs.append(_measure("--episodes-dir", str(eps), "--out", str(out), *extra))
                if k:
                    shutil.rmtree(out)
            return min(runs, key=lambda r: r["run_s"])

        results = {
            "local, 1 process": best("local1", "--engine", "local", "--cpus", "1"),
            "local pool, 2 processes": best("local2", "--engine", "local", "--cpus", "2"),
            "embedded Ray, 1 CPU": best("ray1", "--engine", "ray", "--cpus", "1"),
            "embedded Ray, 2 CPUs": best("ray2", "--engine", "ray", "--cpus", "2"),
        }
        port = _free_port()
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        t = time.perf_counter()
        start = subprocess.run([RAY, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                                "--disable-usage-stats"], capture_output=True, text=True, env=env)
        cluster_start = time.perf_counter() - t
        if start.returncode != 0:
            print(start.stdout, start.stderr)
            return 1
        try:
            address = f"127.0.0.1:{port}"
            results["ray start cluster, 2 CPUs"] = best("cluster", "--engine", "ray", "--address", address, "--cpus", "2")
            os.environ["BENCH_NOOP"] = str(args.noop)
            noop_cluster = _measure("--episodes-dir", str(eps), "--engine", "ray", "--address", address, "--cpus", "2")
        finally:
            subprocess.run([RAY, "stop", "--force"], capture_output=True, env=env)
        noop_local = _measure("--episodes-dir", str(eps), "--engine", "local", "--cpus", "1")
        os.environ.pop("BENCH_NOOP")
        base = _tree(tmp / "local1-0")
        same = all(_tree(tmp / f"{k}-0") == base for k in ("local2", "ray1", "ray2", "cluster"))
        print(f"{'configuration':28s}{'start-up s':>11s}{'run s':>8s}{'samples/s':>11s}")
        for label, r in results.items():
            print(f"{label:28s}{r['startup_s']:11.2f}{r['run_s']:8.2f}{r['samples'] / r['run_s']:11.0f}")
        print(f"`ray start --head` (2 CPUs) took {cluster_start:.2f}s before the first command; outputs identical: {same}")
        per_task_ray = noop_cluster["noop_s"] / noop_cluster["noop_items"] * 1e3
        per_call = noop_local["noop_s"] / noop_local["noop_items"] * 1e3
        print(f"per-task overhead (no-op items, {args.noop}): Ray {per_task_ray:.2f} ms/task on the cluster, "
              f"in-process {per_call:.4f} ms/call")
        local2 = results["local pool, 2 processes"]["run_s"]
        checks = [
            ("embedded Ray / local pool (2 CPUs)", local2 / results["embedded Ray, 2 CPUs"]["run_s"], 0.8),
            ("ray start cluster / local pool (2 CPUs)", local2 / results["ray start cluster, 2 CPUs"]["run_s"], 0.8),
            ("embedded Ray 2 CPUs / 1 CPU",
             results["embedded Ray, 1 CPU"]["run_s"] / results["embedded Ray, 2 CPUs"]["run_s"], 1.3),
        ]
        ok = same
        for label, ratio, target in checks:
            met = ratio >= target
            ok &= met
            print(f"{label:40s} {ratio:5.2f}x  (target >= {target}x: {'met' if met else 'MISSED'})")
        return 0 if ok else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
