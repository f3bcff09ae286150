"""Shared fixtures: every input is built at test time."""

from __future__ import annotations

from pathlib import Path

import pytest

from socnav_data.synthetic import WalkSpec, make_episode

SHORT_WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)
CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"


@pytest.fixture(scope="session")
def episodes_dir(tmp_path_factory) -> Path:
    """Three short synthetic episodes from two recordings (read-only: copy before changing)."""
    root = tmp_path_factory.mktemp("episodes")
    make_episode(root, "walk_a0", seed=1, spec=SHORT_WALK, recording_id="rec_a")
    make_episode(root, "walk_a1", seed=2, spec=SHORT_WALK, recording_id="rec_a")
    make_episode(root, "walk_b0", seed=3, spec=SHORT_WALK, recording_id="rec_b")
    return root
