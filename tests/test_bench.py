"""The benchmarks still run (small sizes; their figures are for `make bench`, not for tests)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_shard_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/shards.py", "--samples", "300", "--repeats", "1"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode in (0, 1), res.stderr  # 1: a target missed at this tiny size
    for line in ("write: socnav / pyarrow", "read: socnav / webdataset", "loader (batched) / delivery",
                 "v1 per-sample", "v2 frames-once", "loader v2 / v1 (batched)", "bytes v1 / v2"):
        assert line in res.stdout


@pytest.mark.slow
def test_validate_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/validate.py", "--samples", "200"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "naive jsonschema" in res.stdout


@pytest.mark.slow
def test_convert_logs_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/convert_logs.py", "--gb", "0.02"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode in (0, 1), res.stderr  # 1: a target missed at this tiny size
    for line in ("bag: ", "bare rosbags read", "fingerprint (sha256)", "convert (pass-through, 4 Hz) / bare read",
                 "convert (pass-through, every image) / bare read", "peak RSS (convert, 4 Hz) 2x bag / 1x bag"):
        assert line in res.stdout
    assert "MB/s" in res.stdout and "images/s" in res.stdout


@pytest.mark.slow
def test_grid_astar_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/grid_astar.py", "--queries", "60", "--reference-queries", "5",
                          "--ompl-queries", "2"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode in (0, 1), res.stderr  # 1: a target missed
    if res.stdout.startswith("skipped:"):
        pytest.skip(res.stdout.strip())  # no MovingAI corpus beside the repository
    for line in ("grid A* build (GridPlanner)", "mismatches vs optimal lengths: 0 of 60", "networkx A*, subset",
                 "grid A*, same subset", "networkx lengths disagreeing with ours: 0 of 5", "OMPL rrtstar (1 s limit): solved",
                 "grid A* / networkx A* queries/s (subset)"):
        assert line in res.stdout, res.stdout
    assert "queries/s" in res.stdout


@pytest.mark.slow
def test_plan_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/plan.py", "--km2", "0.2", "--trajectories", "10"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode in (0, 1), res.stderr  # 1: a target missed
    for line in ("city: ", "load_map (PGM + distance transform)", "network (given): load + check", "plan_map (given network)",
                 "network (extracted): extract + check", "whole stage run() (given network)",
                 "peak RSS, whole stage (given network)", "rejected (given network, manifest):",
                 "offending edges of the given network"):
        assert line in res.stdout, res.stdout
    assert "trajectories/s" in res.stdout and "MiB" in res.stdout
    assert "0 offending edges" in res.stdout  # the synthetic network lies on the sidewalks' centrelines


@pytest.mark.slow
def test_video_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/video.py", "--seconds", "20", "--fps", "3", "--clips", "street,whip"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode in (0, 1), res.stderr[-2000:]
    for line in ("3 fps:", "ATE rigid, m (street 3 fps)", "CPU s per minute of video (street 3 fps)", "metric depth",
                 "share of frames in accepted segments (whip, windowed)", "worst ATE of an accepted segment, m (whip, windowed)"):
        assert line in res.stdout, res.stdout


@pytest.mark.slow
def test_train_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/train.py", "--quick"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]  # quick mode applies no target: only a failure exits non-zero
    for line in ("quick mode", "(b) model step alone", "(a) loader alone", "(c) train()", "serial bound",
                 "train / min(loader, model), num_workers=0 (preset)", "| model (tiny) |", "| constant_velocity |",
                 "| straight_to_goal |", "MAOE all, model / better baseline", "overfit: flow (main) loss after",
                 "peak RSS, tiny training run, MiB"):
        assert line in res.stdout, res.stdout


@pytest.mark.slow
def test_render_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/render.py", "--quick"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode == 0, res.stderr
    for line in ("scene: synthetic city", "RESULT render+jpeg/cast ratio", "render + JPEG / cast alone, 224x224",
                 "time to render 1 km at 5 fps"):
        assert line in res.stdout, res.stdout


@pytest.mark.slow
def test_grpo_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/grpo.py", "--quick"], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert res.returncode == 0, res.stderr
    for line in ("rendered Episodes", "reward total", "waypoints on traversable cells", "RESULT safe_grpo/imitation"):
        assert line in res.stdout, res.stdout


@pytest.mark.slow
def test_cot_benchmark_runs():
    res = subprocess.run([sys.executable, "bench/cot.py", "--requests", "50", "--repeats", "1", "--episodes", "1"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode in (0, 1), res.stderr
    for line in ("bare HTTP round trip", "client / bare HTTP round trip", "stage overhead per sample"):
        assert line in res.stdout, res.stdout


@pytest.mark.slow
def test_engine_benchmark_runs():
    pytest.importorskip("ray", reason="ray is not installed (the `ray` extra: make setup-ray)")
    res = subprocess.run([sys.executable, "bench/engine.py", "--episodes", "12", "--repeats", "1", "--noop", "50"],
                         capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert res.returncode in (0, 1), res.stderr[-2000:]
    for line in ("embedded Ray / local pool (2 CPUs)", "ray start cluster / local pool", "per-task overhead",
                 "outputs identical: True"):
        assert line in res.stdout, res.stdout
