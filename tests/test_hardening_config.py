"""Issue 10, finding 9: one typed config system. Every `--set` is applied, then the whole config is
checked once against its declared types; each reported reproduction fails before and passes after."""

from __future__ import annotations

import dataclasses
import itertools
import json

import pytest

from cli.main import apply_overrides, main
from pipelines import build_samples, demo, extract_frames, plan_trajectories, reconstruct_sfm
from pipelines._stage import config_hash
from socnav_data.config import check_config
from socnav_data.errors import ConfigError
from socnav_data.logs.presets import presets

SPLIT_SETS = ["splits.train=0.5", "splits.val=0.25", "splits.test=0.25"]


@pytest.mark.parametrize("order", list(itertools.permutations(SPLIT_SETS)))
def test_split_shares_can_be_changed_in_any_order(order):
    cfg = apply_overrides(build_samples.PRESETS["default"], list(order))
    assert (cfg.splits.train, cfg.splits.val, cfg.splits.test) == (0.5, 0.25, 0.25)


def test_dependent_fields_in_either_order():
    for pairs in (["rows_per_file=50", "row_group_rows=10"], ["row_group_rows=10", "rows_per_file=50"]):
        cfg = apply_overrides(build_samples.PRESETS["default"], pairs)
        assert (cfg.rows_per_file, cfg.row_group_rows) == (50, 10)


def test_optional_fields_take_their_declared_type(tmp_path):
    tree = tmp_path / "vocab.bin"
    tree.write_bytes(b"\0")
    cfg = apply_overrides(reconstruct_sfm.PRESETS["default"], [
        f"sfm.vocab_tree_path={tree}", "sfm.loop_detection=true", "sfm.camera=500,500,320,240"])
    assert cfg.sfm.vocab_tree_path == str(tree) and cfg.sfm.loop_detection is True
    assert cfg.sfm.camera == (500.0, 500.0, 320.0, 240.0)
    assert apply_overrides(cfg, ["sfm.camera=none", "sfm.loop_detection=false"]).sfm.camera is None
    assert apply_overrides(build_samples.PRESETS["default"], ["samples.max_pose_gap_s=0.3"]).samples.max_pose_gap_s == 0.3


def test_list_fields_hold_numbers_and_are_checked():
    cfg = apply_overrides(reconstruct_sfm.PRESETS["default"], ["scale.walking_speed_mps=5,15"])
    assert cfg.scale.walking_speed_mps == (5.0, 15.0)  # floats, not ['5', '15'] (SfM crashed 18 s later)
    with pytest.raises(ConfigError, match="slowest < fastest"):
        apply_overrides(cfg, ["scale.walking_speed_mps=2,1"])
    with pytest.raises(ConfigError, match=r"config \[scale.walking_speed_mps\[0\]\]: Input should be greater than 0"):
        apply_overrides(cfg, ["scale.walking_speed_mps=-1,5"])
    with pytest.raises(ConfigError, match="at most 2 items"):
        apply_overrides(cfg, ["scale.walking_speed_mps=1,2,3"])


def test_every_problem_is_reported_together_naming_its_field(capsys):
    code = main(["reconstruct", "frames", "--out", "o", "--show-config", "--set", "sfm.max_image_size=-1",
                 "--set", "sfm.num_threads=0", "--set", "stitch.max_rmse_m=nan", "--set", "sfm.mapper=fast"])
    err = capsys.readouterr().err
    assert code == ConfigError.exit_code
    assert "4 problems" in err
    for text in ("sfm.max_image_size: Input should be greater than or equal to 1 (got '-1')",
                 "sfm.num_threads: Input should be greater than or equal to 1",
                 "stitch.max_rmse_m: Input should be greater than 0 (got 'nan')",
                 "sfm.mapper: Input should be 'incremental' or 'global'"):
        assert text in err


def test_unknown_backend_and_sections_are_refused(capsys):
    assert main(["reconstruct", "f", "--out", "o", "--show-config", "--set", "backend=nope"]) == 2
    assert "'nope': known are colmap" in capsys.readouterr().err
    assert main(["build-samples", "e", "--out", "o", "--show-config", "--set", "samples=3"]) == 2
    err = capsys.readouterr().err
    assert "is a section, not a value" in err and "samples.sample_rate_hz" in err and "Traceback" not in err
    assert main(["build-samples", "e", "--out", "o", "--show-config", "--set", "rows_per_file.x=3"]) == 2
    assert "is a value, not a section" in capsys.readouterr().err
    assert main(["build-samples", "e", "--out", "o", "--show-config", "--set", "nope"]) == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err


def test_a_field_of_a_section_the_preset_leaves_off(capsys):
    assert main(["demo", "--preset", "tiny", "--out", "o", "--set", "street.duration_s=10"]) == 2
    err = capsys.readouterr().err
    assert "'street' is off (none) in this preset" in err and "Traceback" not in err


def test_nan_is_refused_even_where_no_range_is_declared():
    with pytest.raises(ConfigError, match="not a finite number"):
        apply_overrides(extract_frames.PRESETS["default"], ["cut_similarity=nan"])


def test_show_config_prints_typed_values(capsys):
    assert main(["reconstruct", "f", "--out", "o", "--show-config", "--set", "scale.walking_speed_mps=1,2"]) == 0
    assert json.loads(capsys.readouterr().out)["scale"]["walking_speed_mps"] == [1.0, 2.0]


def _all_presets():
    for mod in (build_samples, demo, extract_frames, plan_trajectories, reconstruct_sfm):
        for name, cfg in mod.PRESETS.items():
            yield f"{mod.__name__}:{name}", cfg
    for name, cfg in presets().items():
        yield f"convert_logs:{name}", cfg


@pytest.mark.parametrize(("name", "cfg"), list(_all_presets()), ids=lambda v: v if isinstance(v, str) else "")
def test_every_preset_passes_its_own_types_unchanged(name, cfg):
    """Checking must not change a preset (its config hash is the cache key of finished outputs)."""
    checked = check_config(type(cfg), dataclasses.asdict(cfg))
    assert checked == cfg and config_hash(checked) == config_hash(cfg)  # == alone has 50 == 50.0
