"""Issue 10, findings 1 and 2: no user data lost to concurrent runs, stale 'up to date' checks or
`--overwrite`. Each test reproduces the reported failure with real processes and files."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cli.main import main
from pipelines import build_samples, convert_logs
from socnav_data.errors import OutputLockedError, UnsafeOutputError
from socnav_data.logs.presets import presets
from socnav_data.logs.synthetic_logs import BagSpec, write_bag
from socnav_data.outputs import OutputLock, lock_path
from socnav_data.synthetic import WalkSpec
from socnav_data.validate import validate

SOCNAV = str(Path(sys.executable).parent / "socnav")
SMALL = build_samples.PRESETS["small"]
BAG = BagSpec(walk=WalkSpec(duration_s=12.0, pose_rate_hz=20.0, frame_rate_hz=5.0, stop_at_s=4.0, turn_at_s=7.0))


def _holder(out: Path) -> subprocess.Popen:
    """A separate process that takes the output's lock and sleeps (prints 'locked' once it holds it)."""
    code = ("import sys,time; from socnav_data.outputs import OutputLock\n"
            f"with OutputLock({str(out)!r}):\n    print('locked', flush=True); time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_run_into_a_locked_output_is_refused_naming_the_holder(tmp_path, episodes_dir, capsys):
    out = tmp_path / "ds"
    holder = _holder(out)
    try:
        with pytest.raises(OutputLockedError, match=f"pid {holder.pid} on "):
            build_samples.run(SMALL, [episodes_dir], out, progress=False)
        assert main(["build-samples", str(episodes_dir), "--out", str(out), "-q"]) == OutputLockedError.exit_code
        err = capsys.readouterr().err
        assert f"pid {holder.pid}" in err and "started" in err and "wait for it to finish" in err
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_lock_left_by_a_killed_run_is_recognised_as_stale(tmp_path, episodes_dir, caplog):
    out = tmp_path / "ds"
    holder = _holder(out)
    os.kill(holder.pid, signal.SIGKILL)  # dies holding it: the file stays, the kernel frees the flock
    holder.wait()
    assert lock_path(out).is_file()
    res = build_samples.run(SMALL, [episodes_dir], out, progress=False)
    assert res.counts["total"] > 0 and "stale lock" in caplog.text
    assert not lock_path(out).exists()  # released at the end of the run


_RUNNER = """import sys
from cli.main import main
from pipelines import build_samples  # imported before 'go', so the second run starts at once
print('ready', flush=True)
sys.stdin.readline()
sys.exit(main(sys.argv[1:]))
"""


def _race(out: Path, args: list[str]) -> tuple[list[int], list[str], int]:
    """Two pre-imported runs into `out`; the second starts the moment the first holds the lock."""
    procs = [subprocess.Popen([sys.executable, "-c", _RUNNER, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    procs[0].stdin.write("go\n")
    procs[0].stdin.flush()
    deadline = time.monotonic() + 60
    while not lock_path(out).exists() and procs[0].poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    procs[1].stdin.write("go\n")
    procs[1].stdin.flush()
    errs = [p.communicate(timeout=300)[1] for p in procs]
    return [p.returncode for p in procs], errs, procs[0].pid


def test_two_concurrent_runs_never_leave_a_damaged_output(tmp_path, episodes_dir):
    """The reported race: two build-samples into one --out at once (one winner exited 0 with shards
    missing, the other died in _merge). The second starts while the first holds the output; on a busy
    machine the first may finish before, so up to three trials, at least one of which must overlap."""
    overlapped = 0
    for trial in range(3):
        out = tmp_path / f"cc{trial}"
        args = ["build-samples", str(episodes_dir), "--out", str(out), "--preset", "small", "-q",
                "--set", "rows_per_file=10", "--set", "row_group_rows=5"]
        codes, errs, first_pid = _race(out, args)
        assert codes in ([0, 0], [0, OutputLockedError.exit_code]), errs
        assert not any("Traceback" in e for e in errs)
        if codes[1] == OutputLockedError.exit_code:
            overlapped += 1
            assert "another run is writing this output" in errs[1] and f"pid {first_pid}" in errs[1]
        report = validate(out, progress=False)
        assert report.ok and report.files > 2, report.problems[:5]
        # A rerun says up to date only because every listed file is there.
        rerun = subprocess.run([SOCNAV, *args], capture_output=True, text=True, timeout=300)
        assert rerun.returncode == 0 and "up to date" in rerun.stdout
        if overlapped:
            break
    assert overlapped, "the second run never started while the first held the output"


def test_up_to_date_check_looks_at_the_files(tmp_path, episodes_dir, caplog):
    out = tmp_path / "ds"
    first = build_samples.run(SMALL, [episodes_dir], out, progress=False)
    shard = out / first.manifest["files"][0]["path"]
    original = shard.read_bytes()
    shard.unlink()  # a shard gone: the rerun rebuilds instead of saying "up to date"
    again = build_samples.run(SMALL, [episodes_dir], out, progress=False)
    assert not again.skipped and "missing" in caplog.text
    assert shard.read_bytes() == original
    # One byte flipped, same size: only --verify (sha256) sees it.
    data = bytearray(original)
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert build_samples.run(SMALL, [episodes_dir], out, progress=False).skipped
    rebuilt = build_samples.run(SMALL, [episodes_dir], out, progress=False, verify=True)
    assert not rebuilt.skipped and shard.read_bytes() == original
    assert build_samples.run(SMALL, [episodes_dir], out, progress=False, verify=True).skipped


def _logs_copy(tmp_path: Path) -> Path:
    logs = tmp_path / "in" / "logs_copy"
    logs.mkdir(parents=True)
    write_bag(logs / "a.bag", BAG)
    (logs / "thesis.txt").write_text("three years of work\n")
    return logs


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_overwrite_never_deletes_inputs(tmp_path, episodes_dir, capsys):
    logs = _logs_copy(tmp_path)
    before = _tree(tmp_path / "in")
    # The output is the input folder.
    assert main(["convert-logs", str(logs), "--out", str(logs), "--overwrite", "-q"]) == UnsafeOutputError.exit_code
    assert "the output is the input" in capsys.readouterr().err
    # The output holds the input (a bag two levels down).
    assert main(["convert-logs", str(logs / "a.bag"), "--out", str(tmp_path / "in"), "--overwrite", "-q"]) == 3
    assert "holds the input" in capsys.readouterr().err
    # The output lies inside the input folder.
    assert main(["convert-logs", str(logs), "--out", str(logs / "episodes"), "-q"]) == 3
    assert "lies inside the input" in capsys.readouterr().err
    assert _tree(tmp_path / "in") == before
    # build-samples over the Episode folder it reads (named through a symlink, too).
    eps = tmp_path / "eps"
    shutil.copytree(episodes_dir, eps)
    (tmp_path / "eps_link").symlink_to(eps)
    ep_before = _tree(eps)
    with pytest.raises(UnsafeOutputError, match="is a symbolic link"):
        build_samples.run(SMALL, [eps], tmp_path / "eps_link", overwrite=True, progress=False)
    with pytest.raises(UnsafeOutputError, match="is the input"):
        build_samples.run(SMALL, [tmp_path / "eps_link"], eps, overwrite=True, progress=False)
    with pytest.raises(UnsafeOutputError, match="holds the input"):
        build_samples.run(SMALL, [eps / "walk_a0"], eps, overwrite=True, progress=False)
    assert _tree(eps) == ep_before


def test_overwrite_replaces_only_what_the_same_stage_wrote(tmp_path, episodes_dir, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me\n")
    with pytest.raises(UnsafeOutputError, match="no socnav stage wrote it") as info:
        build_samples.run(SMALL, [episodes_dir], mine, overwrite=True, progress=False)
    assert f"rm -r '{mine}'" in str(info.value)
    assert (mine / "notes.txt").read_text() == "keep me\n"
    # A folder another stage wrote (Episodes from convert-logs) is not replaced by build-samples.
    logs = _logs_copy(tmp_path)
    eps = tmp_path / "real_eps"
    convert_logs.run(presets()["scand_spot"], [logs / "a.bag"], eps, preset="scand_spot", progress=False)
    before = _tree(eps)
    assert main(["build-samples", str(episodes_dir), "--out", str(eps), "--overwrite", "-q"]) == 3
    assert "written by stage convert_logs, not build_samples" in capsys.readouterr().err
    assert _tree(eps) == before
    # A damaged manifest does not make a folder ours either.
    (eps / "_manifest.json").write_bytes(b"\xff\xfe not json")
    with pytest.raises(UnsafeOutputError, match="unreadable"):
        convert_logs.run(presets()["scand_spot"], [logs / "a.bag"], eps, preset="scand_spot", overwrite=True, progress=False)
    # The same stage's own output is replaced on --overwrite (other config).
    ds = tmp_path / "ds"
    build_samples.run(SMALL, [episodes_dir], ds, progress=False)
    res = build_samples.run(build_samples.PRESETS["default"], [episodes_dir], ds, overwrite=True, progress=False)
    assert not res.skipped and validate(ds, progress=False).ok


def test_demo_never_replaces_a_folder_it_did_not_write(tmp_path):
    from pipelines import demo

    out = tmp_path / "demo"
    (out / "episodes").mkdir(parents=True)
    (out / "episodes" / "mine.txt").write_text("not the demo's\n")
    with pytest.raises(UnsafeOutputError, match="the demo did not write it"):
        demo.run(demo.PRESETS["tiny"], out, overwrite=True, progress=False)
    assert (out / "episodes" / "mine.txt").is_file()


def test_lock_is_exclusive_within_one_process_too(tmp_path):
    out = tmp_path / "x"
    with OutputLock(out):
        with pytest.raises(OutputLockedError):
            with OutputLock(out):
                pass
    with OutputLock(out):  # released: taken again
        pass


def _stage_calls(tmp_path: Path, episodes_dir: Path):
    """Each stage's run() on a small input of its own kind, into `out`."""
    from pipelines import extract_frames, plan_trajectories, reconstruct_sfm
    from socnav_data.sim.synthetic import CitySpec, write_city

    logs = _logs_copy(tmp_path)
    city_yaml, city_net = write_city(tmp_path / "maps", "city", CitySpec())
    return {
        "build_samples": lambda out: build_samples.run(SMALL, [episodes_dir], out, progress=False),
        "convert_logs": lambda out: convert_logs.run(presets()["scand_spot"], [logs / "a.bag"], out, progress=False),
        "plan_trajectories": lambda out: plan_trajectories.run(plan_trajectories.PRESETS["small"], city_yaml, city_net, out),
        "extract_frames": lambda out: extract_frames.run(extract_frames.PRESETS["default"], [logs], out, progress=False),
        "reconstruct_sfm": lambda out: reconstruct_sfm.run(reconstruct_sfm.PRESETS["default"], [logs], out, progress=False),
    }


def test_every_stage_takes_the_lock_before_any_work(tmp_path, episodes_dir):
    """Concurrent convert-logs into one folder crashed with tracebacks: every stage is guarded alike."""
    for name, call in _stage_calls(tmp_path, episodes_dir).items():
        out = tmp_path / f"out_{name}"
        with OutputLock(out):
            with pytest.raises(OutputLockedError, match="another run is writing this output"):
                call(out)
        assert not out.exists(), name


def test_an_internal_error_is_not_offered_as_a_retry(capsys):
    from cli.main import _report_skips
    from pipelines._stage import StageResult

    skipped = [{"item": "walk_a0", "code": "unexpected_error", "reason": "walk_a0: KeyError: 'x'"},
               {"item": "walk_b0", "code": "worker_died", "reason": "walk_b0: the worker process died"}]
    _report_skips(StageResult("build_samples", Path("o"), False, manifest={"skipped": skipped}))
    err = capsys.readouterr().err
    assert "1 item(s) failed for reasons that may pass on a retry (walk_b0" in err
    assert "internal error (walk_a0): this is a bug in socnav" in err


def test_files_a_user_put_inside_an_output_are_never_deleted(tmp_path, episodes_dir):
    ds = tmp_path / "ds"
    first = build_samples.run(SMALL, [episodes_dir], ds, progress=False)
    (ds / "my_analysis.ipynb").write_text("{}")
    family = Path(first.manifest["files"][0]["path"]).parent
    (ds / family / "notes.txt").write_text("keep\n")
    for call in (lambda: build_samples.run(build_samples.PRESETS["default"], [episodes_dir], ds, overwrite=True,
                                           progress=False),
                 lambda: (Path(ds / first.manifest["files"][0]["path"]).unlink(),  # damaged: a rebuild, no --overwrite
                          build_samples.run(SMALL, [episodes_dir], ds, progress=False))):
        with pytest.raises(UnsafeOutputError, match="its stage did not write") as info:
            call()
        assert "my_analysis.ipynb" in str(info.value) and f"{family.as_posix()}/notes.txt" in str(info.value)
        assert (ds / "my_analysis.ipynb").is_file() and (ds / family / "notes.txt").is_file()
    # Moved out, the rerun finishes the job.
    (ds / "my_analysis.ipynb").unlink()
    (ds / family / "notes.txt").unlink()
    assert not build_samples.run(SMALL, [episodes_dir], ds, progress=False).skipped
    assert validate(ds, progress=False).ok


def test_an_output_whose_lock_cannot_be_created_is_a_typed_error(tmp_path, episodes_dir, capsys):
    (tmp_path / "a_file").write_text("x")
    out = tmp_path / "a_file" / "ds"  # its parent is a file: nothing can be created there
    assert main(["build-samples", str(episodes_dir), "--out", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "cannot create the output's lock" in err and "Traceback" not in err
