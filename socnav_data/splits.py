"""Seeded splits by recording: every episode of a recording (bag, video, scene) lands in one split.

Assignment hashes (seed, recording id) to a number in [0, 1): it depends on nothing else, so adding
recordings to a dataset never moves an existing recording to another split (no test-set leakage when a
dataset grows), and the same seed always gives the same assignment.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass

from .config import Seed, Share
from .errors import ConfigError

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SplitSpec:
    """Target shares of recordings per split (they must add up to 1)."""

    train: Share = 0.8
    val: Share = 0.1
    test: Share = 0.1
    seed: Seed = 0

    def __post_init__(self) -> None:
        shares = (self.train, self.val, self.test)
        if any(s < 0 for s in shares) or abs(sum(shares) - 1.0) > 1e-9:
            raise ConfigError(None, "split", f"shares {shares} must be non-negative and add up to 1")


def _unit(seed: int, recording_id: str) -> float:
    digest = hashlib.sha256(f"{seed}\x00{recording_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_of(recording_id: str, spec: SplitSpec) -> str:
    """The split of one recording."""
    u = _unit(spec.seed, recording_id)
    if u < spec.train:
        return "train"
    if u < spec.train + spec.val:
        return "val"
    return "test"


def assign_splits(recording_ids: Iterable[str], spec: SplitSpec) -> dict[str, str]:
    """recording_id -> split for every distinct recording, sorted by id."""
    return {r: split_of(r, spec) for r in sorted(set(recording_ids))}


def overlapping_recordings(pairs: Iterable[tuple[str, str]]) -> dict[str, list[str]]:
    """From (recording_id, split) pairs, the recordings seen in more than one split."""
    seen: dict[str, set[str]] = {}
    for rec, split in pairs:
        seen.setdefault(rec, set()).add(split)
    return {r: sorted(s) for r, s in sorted(seen.items()) if len(s) > 1}
