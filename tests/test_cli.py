"""The `socnav` command line: help for every stage, overrides, error messages and exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import apply_overrides, build_parser, main
from pipelines import build_samples

ROOT = Path(__file__).resolve().parents[1]


def _commands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


@pytest.mark.parametrize("command", _commands())
def test_every_stage_has_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert f"socnav {command}" in out and "--" in out


def test_console_script_runs():
    exe = Path(sys.executable).parent / "socnav"
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True).stdout
    for command in _commands():
        assert command in out


def test_overrides_replace_nested_fields():
    cfg = apply_overrides(build_samples.PRESETS["default"], ["samples.sample_rate_hz=2", "splits.seed=7",
                                                            "samples.max_pose_gap_s=0.3", "rows_per_file=500"])
    assert cfg.samples.sample_rate_hz == 2.0 and cfg.splits.seed == 7
    assert cfg.samples.max_pose_gap_s == 0.3 and cfg.rows_per_file == 500
    assert build_samples.PRESETS["default"].samples.sample_rate_hz == 1.0  # presets untouched


def test_bad_override_and_preset_give_exit_code_2(tmp_path, capsys):
    assert main(["build-samples", str(tmp_path), "--out", str(tmp_path / "o"), "--set", "samples.nope=1"]) == 2
    assert "unknown config field" in capsys.readouterr().err
    assert main(["build-samples", str(tmp_path), "--out", str(tmp_path / "o"), "--preset", "huge"]) == 2
    assert "unknown preset 'huge'" in capsys.readouterr().err


def test_show_config(capsys, tmp_path):
    assert main(["build-samples", str(tmp_path), "--out", str(tmp_path), "--set", "samples.seed=4", "--show-config"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"]["seed"] == 4


def test_build_then_validate_prints_one_line_summaries(tmp_path, episodes_dir, capsys):
    out = tmp_path / "ds"
    assert main(["build-samples", str(episodes_dir), "--out", str(out), "--preset", "small", "-q"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("build_samples: samples=") and "episodes=3" in line
    assert main(["validate", str(out), "-q"]) == 0
    assert capsys.readouterr().out.strip().startswith("validate: ok files=")
    # An existing output built with another config: the message says what to do.
    assert main(["build-samples", str(episodes_dir), "--out", str(out), "--set", "samples.seed=9", "-q"]) == 3
    assert "--overwrite" in capsys.readouterr().err


def test_validate_missing_path(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nothing")]) == 1
    assert "no such file or folder" in capsys.readouterr().err


def test_preview_draws_a_png(tmp_path, episodes_dir, capsys):
    import cv2

    out = tmp_path / "ds"
    assert main(["build-samples", str(episodes_dir), "--out", str(out), "--preset", "small", "-q"]) == 0
    capsys.readouterr()
    png = tmp_path / "p.png"
    assert main(["preview", str(out), "--out", str(png), "--n", "4"]) == 0
    assert capsys.readouterr().out.startswith("preview: 4 samples")
    img = cv2.imread(str(png))
    assert img.shape[0] == 4 * (18 + 120) and img.shape[1] > 6 * 120
    (tmp_path / "empty").mkdir()
    assert main(["preview", str(tmp_path / "empty"), "--out", str(png)]) == 1
    assert "no samples to preview" in capsys.readouterr().err


def test_reconstruct_options_are_checked_before_any_work(tmp_path, capsys):
    frames = tmp_path / "frames"  # beside the output: an output inside its input is refused
    frames.mkdir()
    assert main(["reconstruct", str(frames), "--out", str(tmp_path / "o"), "--scale-from", "metric_depth"]) == 2
    assert "metric_depth needs depth maps" in capsys.readouterr().err
    assert main(["reconstruct", str(frames), "--out", str(tmp_path / "o"), "--intrinsics", "500,500"]) == 2
    assert "fx,fy,cx,cy" in capsys.readouterr().err
    assert main(["reconstruct", str(frames), "--out", str(tmp_path / "o"), "--set", "retries=seed,twice"]) == 2
    assert "'seed' or 'mapper'" in capsys.readouterr().err
    assert main(["reconstruct", str(frames), "--out", str(tmp_path / "o"), "--depth", str(tmp_path / "none")]) in (1, 2)
    assert not (tmp_path / "o").exists()


def test_loop_detection_without_a_vocabulary_tree_says_what_to_do(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o"), "--set", "sfm.loop_detection=true"]) == 2
    err = capsys.readouterr().err
    assert "sfm.vocab_tree_path" in err and "vocabulary tree" in err
