"""`--engine ray`: the same bytes as the local engine, faults survived, a clear error for an unreachable
head. Tests that start a cluster are slow; all skip without Ray (the `ray` extra, `make setup-ray`)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipelines import build_samples
from socnav_data.engine import current_engine, run_items, use_engine
from socnav_data.errors import ConfigError, EngineError, SocnavError
from socnav_data.synthetic import WalkSpec, make_episode

ray = pytest.importorskip("ray", reason="ray is not installed (the `ray` extra: make setup-ray)")

ROOT = Path(__file__).resolve().parents[1]
SOCNAV = str(Path(sys.executable).parent / "socnav")
WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tree(root: Path) -> dict[str, bytes]:
    """Every file's bytes but the card's (it names its folder: the one thing two folders differ by)."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "README.md"}


@pytest.fixture
def engine_reset():
    yield
    use_engine(None)
    from socnav_data import ray_engine

    ray_engine.shutdown()


# ---------------------------------------------------------------------------------------------- fast
def test_engine_choice_from_call_cli_and_environment(monkeypatch, engine_reset):
    monkeypatch.delenv("SOCNAV_ENGINE", raising=False)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert current_engine() == ("local", None)
    monkeypatch.setenv("SOCNAV_ENGINE", "ray")
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")
    assert current_engine() == ("ray", "10.0.0.1:6379")
    use_engine("local")
    assert current_engine() == ("local", "10.0.0.1:6379")
    with pytest.raises(ConfigError, match="unknown engine 'spark'"):
        use_engine("spark")
    monkeypatch.setenv("SOCNAV_ENGINE", "spark")
    use_engine(None)
    with pytest.raises(ConfigError, match="SOCNAV_ENGINE"):
        current_engine()


def test_an_unreachable_head_is_a_clear_error_naming_the_address(engine_reset):
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there
    t = time.perf_counter()
    use_engine("ray", address)
    with pytest.raises(EngineError) as info:
        list(run_items(len, [("a", "x")], progress=False))
    assert address in str(info.value) and "ray start --head" in str(info.value)
    assert time.perf_counter() - t < 30


def test_the_cli_names_the_unreachable_head(tmp_path, episodes_dir):
    address = f"127.0.0.1:{_free_port()}"
    res = subprocess.run([SOCNAV, "build-samples", str(episodes_dir), "--out", str(tmp_path / "o"), "--engine", "ray",
                          "--ray-address", address, "-q"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == EngineError.exit_code
    assert f"cannot reach the Ray head at {address}" in res.stderr
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------ helpers run inside Ray tasks
def _die_once(marker: str) -> str:
    """SIGKILL its own worker process the first time (marker absent), return the second time."""
    path = Path(marker)
    if not path.exists():
        path.write_text("killed once")
        os.kill(os.getpid(), signal.SIGKILL)
    return path.name


def _die_or_live(name: str) -> str:
    """Kill its worker for item "x" every time (Ray's retries all fail); return the others."""
    if name == "x":
        os.kill(os.getpid(), signal.SIGKILL)
    return name


def _refuse(name: str) -> str:
    if name == "bad":
        raise SocnavError(None, "item", f"{name} refused")
    return name.upper()


def _build_unit_killed_once(unit):
    """build_samples' unit function, whose worker is killed mid-item the first time for each unit."""
    marker = Path(unit.out_path).with_suffix(".killed")
    if not marker.exists():
        marker.write_text("1")
        Path(unit.out_path).with_suffix(".parquet.partial-debris").write_bytes(b"half")  # as if mid-write
        os.kill(os.getpid(), signal.SIGKILL)
    return build_samples._build_unit(unit)


# ---------------------------------------------------------------------------------------------- slow
@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ray_eps")
    for i in range(6):
        make_episode(root, f"walk_{i}", seed=40 + i, spec=WALK, recording_id=f"rec_{i % 4}")
    return root


@pytest.mark.slow
def test_items_on_ray_come_back_in_order_with_skips_and_a_retried_kill(tmp_path, engine_reset):
    items = [(n, n) for n in ("a", "bad", "c")]
    res = list(run_items(_refuse, items, engine="ray", workers=2, progress=False))
    assert [r.item_id for r in res] == ["a", "bad", "c"]
    assert [r.value for r in res if r.ok] == ["A", "C"]
    bad = res[1]
    assert not bad.ok and bad.code == SocnavError.code and "bad refused" in bad.message
    # A worker SIGKILLed mid-item: Ray reruns the task, the run completes.
    markers = [(f"m{i}", str(tmp_path / f"m{i}")) for i in range(3)]
    res = list(run_items(_die_once, markers, engine="ray", workers=2, progress=False))
    assert all(r.ok for r in res) and [r.value for r in res] == ["m0", "m1", "m2"]
    # A worker killed every time: a counted skip after the retries; the other item goes on.
    res = list(run_items(_die_or_live, [("dies", "x"), ("lives", "y")], engine="ray", workers=2, progress=False))
    assert not res[0].ok and res[0].code == "worker_died" and res[1].ok


@pytest.mark.slow
def test_build_samples_and_validate_on_ray_give_the_local_bytes(episodes, tmp_path, engine_reset):
    from socnav_data.validate import validate

    cfg = build_samples.PRESETS["small"]
    local = build_samples.run(cfg, [episodes], tmp_path / "local", workers=2, progress=False)
    use_engine("ray")
    on_ray = build_samples.run(cfg, [episodes], tmp_path / "ray", workers=2, progress=False)
    assert _tree(tmp_path / "local") == _tree(tmp_path / "ray")
    assert on_ray.counts == local.counts
    report = validate(tmp_path / "ray", workers=2, progress=False)
    assert report.ok and report.files == len(on_ray.manifest["files"])


@pytest.mark.slow
def test_a_worker_killed_mid_unit_is_retried_with_the_same_bytes(episodes, tmp_path, monkeypatch, engine_reset):
    cfg = build_samples.PRESETS["small"]
    build_samples.run(cfg, [episodes], tmp_path / "local", progress=False)
    monkeypatch.setattr(build_samples, "_build_unit", _build_unit_killed_once)
    use_engine("ray")
    res = build_samples.run(cfg, [episodes], tmp_path / "ray", workers=2, progress=False)
    assert res.manifest["skipped"] == []
    assert _tree(tmp_path / "local") == _tree(tmp_path / "ray")


@pytest.mark.slow
def test_a_killed_driver_leaves_units_that_a_rerun_reuses(episodes, tmp_path, engine_reset):
    out = tmp_path / "ray"
    eps = tmp_path / "eps"
    for i in range(24):  # enough units that the driver is killed while some remain
        make_episode(eps, f"w{i:02d}", seed=i, spec=WALK, recording_id=f"r{i % 5}")
    proc = subprocess.Popen([SOCNAV, "build-samples", str(eps), "--out", str(out), "--preset", "small", "--engine", "ray",
                             "--workers", "2", "-q"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    units = out.parent / f".{out.name}.partial" / "_units"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(units.rglob("*.json"))) < 3 and proc.poll() is None:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its embedded cluster
    proc.wait()
    subprocess.run(["pkill", "-9", "-f", "ray::"], check=False)  # stray workers of the killed cluster
    assert not (out / "_manifest.json").exists()  # nothing that looks complete
    finished = len(list(units.rglob("*.json")))
    assert finished >= 3
    use_engine("ray")
    res = build_samples.run(build_samples.PRESETS["small"], [eps], out, workers=2, progress=False)
    assert res.resumed >= finished - 1  # the units finished before the kill are reused
    local = build_samples.run(build_samples.PRESETS["small"], [eps], tmp_path / "local", progress=False, workers=2)
    assert _tree(out) == _tree(tmp_path / "local") and local.counts == res.counts


@pytest.mark.slow
def test_a_ray_start_cluster_on_this_machine(episodes, tmp_path, engine_reset):
    """`ray start --head`, then the same command with --ray-address: the local bytes."""
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    ray_bin = str(Path(sys.executable).parent / "ray")
    start = subprocess.run([ray_bin, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                            "--disable-usage-stats"], capture_output=True, text=True, env=env)
    assert start.returncode == 0, start.stdout + start.stderr
    try:
        address = f"127.0.0.1:{port}"
        build_samples.run(build_samples.PRESETS["small"], [episodes], tmp_path / "local", progress=False)
        res = subprocess.run([SOCNAV, "build-samples", str(episodes), "--out", str(tmp_path / "cluster"), "--preset", "small",
                              "--ray-address", address, "-q"], capture_output=True, text=True, cwd=ROOT, env=env)
        assert res.returncode == 0, res.stderr
        assert _tree(tmp_path / "cluster") == _tree(tmp_path / "local")
        manifest = json.loads((tmp_path / "cluster" / "_manifest.json").read_text())
        assert manifest["counts"]["total"] > 0
    finally:
        subprocess.run([ray_bin, "stop", "--force"], capture_output=True, env=env)


DEMO_CFG = """
from dataclasses import replace
from pipelines import demo
cfg = replace(demo.PRESETS["default"], recordings=2, episodes_per_recording=1, bags=1, train=None,
              render=replace(demo.DEMO_RENDER, max_trajectories=2))
"""


@pytest.fixture(scope="module")
def local_demo(tmp_path_factory) -> Path:
    """The reduced demo (every stage with per-item work, video and sim included), run locally."""
    scope: dict = {}
    exec(DEMO_CFG, scope)
    out = tmp_path_factory.mktemp("demo_local") / "demo"
    scope["demo"].run(scope["cfg"], out, workers=2, progress=False)
    return out


def _same_tree(a: Path, b: Path) -> None:
    left, right = _tree(a), _tree(b)
    assert sorted(left) == sorted(right)
    differ = [k for k in left if left[k] != right[k]]
    assert differ == [], differ[:10]
    assert any(k.startswith("video/episodes/") for k in left) and any(k.startswith("sim/episodes/") for k in left)


@pytest.mark.slow
def test_every_stage_of_the_demo_on_ray_gives_the_local_bytes(local_demo, tmp_path, engine_reset):
    """convert-logs, extract-frames, reconstruct (2-CPU tasks), plan, render, build-samples, traversability,
    validate, stats, report and exports on an embedded cluster: the whole demo tree, byte for byte (cards aside)."""
    scope: dict = {}
    exec(DEMO_CFG, scope)
    use_engine("ray")
    scope["demo"].run(scope["cfg"], tmp_path / "demo", workers=2, progress=False)
    _same_tree(local_demo, tmp_path / "demo")


@pytest.mark.slow
def test_every_stage_of_the_demo_on_a_ray_start_cluster(local_demo, tmp_path):
    """The same on a `ray start --head` cluster of this machine, the driver joining it by address."""
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    ray_bin = str(Path(sys.executable).parent / "ray")
    start = subprocess.run([ray_bin, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                            "--disable-usage-stats"], capture_output=True, text=True, env=env)
    assert start.returncode == 0, start.stdout + start.stderr
    try:
        script = DEMO_CFG + f"""
from pathlib import Path
from socnav_data.engine import use_engine
use_engine("ray", "127.0.0.1:{port}")
demo.run(cfg, Path({str(tmp_path / "demo")!r}), workers=2, progress=False)
"""
        res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, env=env)
        assert res.returncode == 0, res.stderr[-3000:]
    finally:
        subprocess.run([ray_bin, "stop", "--force"], capture_output=True, env=env)
    _same_tree(local_demo, tmp_path / "demo")
