"""One observation size per dataset, at build time (issue 11): frames of other sizes are cropped to the
aspect and resized; the intrinsics that go with them follow from the two sizes."""

from __future__ import annotations

import dataclasses

import pytest

from pipelines import build_samples
from socnav_data.synthetic import WalkSpec, make_episode
from socnav_data.training.dataset import ShardDataset
from socnav_data.validate import validate

WIDE = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0, width=640, height=360)


def test_build_time_image_size_gives_one_size_and_a_valid_dataset(tmp_path, episodes_dir):
    make_episode(tmp_path / "wide", "wide_0", seed=9, spec=WIDE, recording_id="rec_w")
    cfg = dataclasses.replace(build_samples.PRESETS["small"], samples=dataclasses.replace(
        build_samples.PRESETS["small"].samples, image_width=224, image_height=160))
    res = build_samples.run(cfg, [episodes_dir, tmp_path / "wide"], tmp_path / "ds", progress=False)
    assert validate(tmp_path / "ds", progress=False).ok  # every JPEG decodes at the row's size
    sizes = set()
    for split in ("train", "val", "test"):
        if res.counts["by_split"].get(split):
            ds = ShardDataset(tmp_path / "ds", split, shuffle=False, batch_size=16, batched=True)  # no image_size needed
            for batch in ds:
                sizes.add(tuple(batch["obs"].shape[-2:]))
    assert sizes == {(160, 224)}
    with pytest.raises(Exception, match="set both"):
        dataclasses.replace(build_samples.PRESETS["small"].samples, image_width=224)


def test_resized_intrinsics_by_hand():
    from socnav_data.samples import resized_intrinsics

    # 640x360 -> 224x160: crop 504x360 from x0 = 68 (aspect 1.4), then scale 224 / 504 = 4/9.
    fx, fy, cx, cy = resized_intrinsics(500.0, 500.0, 320.0, 180.0, 640, 360, 224, 160)
    assert fx == pytest.approx(500 * 4 / 9) and fy == pytest.approx(500 * 160 / 360)
    assert cx == pytest.approx((320 - 68) * 4 / 9) and cy == pytest.approx(180 * 160 / 360)
