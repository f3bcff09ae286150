"""The reconstructor interface: a backend other than pycolmap plugs into reconstruct_sfm unchanged.

The backend here reconstructs from the synthetic street's ground truth (what a perfect learned
reconstructor would return): two overlapping sub-models per chunk, each in its own arbitrary rotated
frame at its own arbitrary scale, with ground points and their tracks. The whole stage then runs on
real extracted frames without SfM: metric scale from the camera height, sub-models stitched on their
shared frames, the stop kept, an Episode that matches the truth.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines import extract_frames as ef
from pipelines import reconstruct_sfm as rs
from socnav_data.episode import find_episodes, read_episode
from socnav_data.errors import ConfigError
from socnav_data.geometry import align_2d
from socnav_data.io.colmap import Model
from socnav_data.video.backend import Attempt, get_backend, register_backend
from socnav_data.video.synthetic import StreetSpec, camera_pose, walk_poses, write_street_video

SPEC = StreetSpec(duration_s=16.0, stop_at_s=6.0, stop_for_s=2.0, turn_at_s=10.0)


class TruthBackend:
    """Sub-models from the ground truth of SPEC (frames found by their times in video.json)."""

    name = "truth"

    def __init__(self, opts) -> None:
        self.opts = opts
        self.calls: list[Attempt] = []

    def reconstruct(self, image_dir: Path, names: list[str], work_dir: Path, attempt: Attempt) -> list[Model]:
        self.calls.append(attempt)
        rec = json.loads((Path(image_dir).parent / "video.json").read_text())
        t_of = {Path(k["file"]).name: k["pts_ns"] / 1e9 for k in rec["kept"]}
        gt = walk_poses(SPEC)
        idx = [int(round(t_of[n] * SPEC.fps)) for n in names]
        rots, centres = zip(*(camera_pose(gt[i, 1], gt[i, 2], gt[i, 3], SPEC.camera_height_m) for i in idx), strict=True)
        rots, centres = np.array(rots), np.array(centres)
        rng = np.random.default_rng(0)
        ground = np.column_stack([rng.uniform(-2, gt[:, 1].max() + 20, 5000), rng.uniform(-5, 5, 5000), np.zeros(5000)])
        cam = np.einsum("kij,kpj->kpi", rots, ground[None] - centres[:, None])
        with np.errstate(divide="ignore", invalid="ignore"):
            u = SPEC.focal_px * cam[..., 0] / cam[..., 2] + SPEC.width / 2
            v = SPEC.focal_px * cam[..., 1] / cam[..., 2] + SPEC.height / 2
        vis = (cam[..., 2] > 0.5) & (u >= 0) & (u < SPEC.width) & (v >= 0) & (v < SPEC.height)
        n = len(names)
        out = []
        for k, (lo, hi) in enumerate([(0, int(0.7 * n)), (int(0.3 * n), n)]):  # two sub-models sharing 40 %
            Q = np.linalg.qr(np.random.default_rng(10 + k).normal(size=(3, 3)))[0]
            Q *= np.sign(np.linalg.det(Q))
            scale = 2.0 + k  # metres per unit, different in each
            sel = vis[lo:hi]
            keep = sel.any(0)
            out.append(Model(list(names[lo:hi]), rots[lo:hi] @ Q.T, centres[lo:hi] @ Q.T / scale, ground[keep] @ Q.T / scale,
                             [np.flatnonzero(sel[:, p]).tolist() for p in np.flatnonzero(keep)], self.opts.camera or (),
                             "PINHOLE", 0.3))
        return out


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("truth")
    write_street_video(root / "street.mp4", SPEC)
    ef.run(ef.PRESETS["default"], [root / "street.mp4"], root / "frames", progress=False)
    return root / "frames"


def test_a_registered_backend_runs_the_whole_stage(frames, tmp_path):
    made: list[TruthBackend] = []
    register_backend("truth", lambda opts: made.append(TruthBackend(opts)) or made[-1])
    cfg = rs.PRESETS["default"]
    K = (SPEC.focal_px, SPEC.focal_px, SPEC.width / 2, SPEC.height / 2)
    cfg = replace(cfg, backend="truth", sfm=replace(cfg.sfm, camera=K))
    res = rs.run(cfg, [frames], tmp_path / "eps", progress=False)
    assert made and made[0].calls == [Attempt("incremental", 0)]  # both sub-models pass: no retry
    (ep,) = [read_episode(p) for p in find_episodes([tmp_path / "eps"])]
    # The two sub-models (2 and 3 m per unit) were scaled each by its own ground plane and joined.
    assert [p["metres_per_unit"] for p in ep.meta.extra["pieces"]] == pytest.approx([2.0, 3.0], rel=1e-3)
    (join,) = ep.meta.extra["joins"]
    assert join["rmse_m"] < 1e-3 and join["shared"] >= 6 and join["relative_scale"] == pytest.approx(1.0, abs=1e-3)
    gt = walk_poses(SPEC)
    x, y, _, _ = ep.poses.interpolate(ep.frame_stamp_ns, 2.0)
    idx = np.round(ep.frame_stamp_ns / 1e9 * SPEC.fps).astype(int)
    assert align_2d(np.stack([x, y], 1), gt[idx, 1:3])[3] < 1e-3
    assert [t.name for t in ep.meta.tags] == ["stationary"]
    assert res.manifest["stats"]["accepted_share"] == 1.0
    assert (tmp_path / "eps" / rs.PICTURE).is_file()


def test_an_unknown_backend_names_the_known_ones():
    with pytest.raises(ConfigError, match="known are colmap"):
        get_backend("vggt", rs.PRESETS["default"].sfm)
