"""The command line as a new user meets it: --version, examples in --help, exit codes that tell usage
errors from bad config, --show-config without inputs, stats and preview on each kind of folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from cli.main import USAGE_EXIT, build_parser, main
from pipelines import build_samples
from socnav_data import __version__
from socnav_data.errors import ConfigError


def _commands() -> list[str]:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return sorted(sub.choices)


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"socnav {__version__}"


@pytest.mark.parametrize("command", _commands())
def test_every_stage_help_has_an_example_of_itself(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps the epilog
    assert "example:" in out and f"socnav {command}" in out.split("example:")[1]


def test_usage_errors_and_bad_config_have_their_own_exit_codes(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["build-samples"])  # no inputs, no --out
    assert info.value.code == USAGE_EXIT != ConfigError.exit_code
    assert "--help" in capsys.readouterr().err
    assert main(["build-samples", str(tmp_path), "--out", str(tmp_path / "o"), "--set", "nope=1"]) == ConfigError.exit_code
    proc = subprocess.run([sys.executable, "-m", "cli.main", "stats"], capture_output=True, text=True)
    assert proc.returncode == USAGE_EXIT


@pytest.mark.parametrize("command", ["build-samples", "convert-logs", "plan", "render", "reconstruct", "extract-frames",
                                     "traversability", "train"])
def test_show_config_needs_no_inputs(command, capsys):
    assert main([command, "--show-config"]) == 0
    assert isinstance(json.loads(capsys.readouterr().out), dict)


@pytest.fixture(scope="module")
def tree(tmp_path_factory, episodes_dir) -> Path:
    root = tmp_path_factory.mktemp("tree")
    build_samples.run(build_samples.PRESETS["small"], [episodes_dir], root / "samples", progress=False)
    build_samples.run(build_samples.PRESETS["default"], [episodes_dir], root / "more" / "samples", progress=False)
    return root


def test_build_samples_writes_stats_and_a_card(tree):
    ds = tree / "samples"
    total = json.loads((ds / "_manifest.json").read_text())["counts"]["total"]
    assert json.loads((ds / "stats.json").read_text())["rows"]["all"] == total
    assert (ds / "README.md").read_text().startswith("---\n")


def test_stats_command_on_a_dataset_and_refusal_elsewhere(tree, tmp_path, capsys):
    assert main(["stats", str(tree / "samples"), "--overwrite", "-q"]) == 0
    assert "dataset_stats:" in capsys.readouterr().out
    assert main(["stats", str(tree), "-q"]) != 0
    assert "error:" in capsys.readouterr().err


def test_preview_refuses_a_folder_of_datasets_naming_them(tree, tmp_path, capsys):
    assert main(["preview", str(tree), "--out", str(tmp_path / "p.png")]) == 1
    err = capsys.readouterr().err
    assert "folder of 2 datasets" in err and "more/samples [sample.point_goal.v2]" in err
    assert not (tmp_path / "p.png").exists()


def test_preview_by_key_and_by_episode(tree, tmp_path, capsys):
    ds = tree / "samples"
    out = tmp_path / "k.png"
    assert main(["preview", str(ds), "--key", "walk_a1/000003", "--key", "walk_b0/000001", "--out", str(out)]) == 0
    assert "2 samples" in capsys.readouterr().out and cv2.imread(str(out)) is not None
    assert main(["preview", str(ds), "--episode", "walk_b0", "--n", "3", "--out", str(out)]) == 0
    assert "3 samples" in capsys.readouterr().out
    assert main(["preview", str(ds), "--key", "walk_zz/000001", "--out", str(out)]) == 1
    assert "no sample with key walk_zz/000001" in capsys.readouterr().err


def test_a_stage_with_many_skips_prints_a_bounded_list(capsys):
    from types import SimpleNamespace

    from cli.main import MAX_SKIPS_SHOWN, _report_skips

    skips = [{"item": f"e{i}", "code": "no_image" if i % 3 else "duplicate", "reason": "r"} for i in range(500)]
    _report_skips(SimpleNamespace(skipped=False, out_dir="data/vqa", manifest={"skipped": skips}))
    err = capsys.readouterr().err.splitlines()
    assert len(err) == MAX_SKIPS_SHOWN + 1
    assert err[-1].startswith(f"... and {500 - MAX_SKIPS_SHOWN} more skipped (no_image=") and "_manifest.json" in err[-1]
