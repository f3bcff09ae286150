"""Converter presets (`LogPreset`): which topics to read and how to filter, loaded from presets.toml.

A preset is a frozen dataclass like every stage config, so `--set image_topics=/a,/b` and
`--show-config` work on it; the named presets live in `presets.toml` beside this file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from functools import cache
from pathlib import Path

from ..config import NonNegativeFloat, PositiveFloat
from ..episode import MAX_GAP_S
from ..errors import ConfigError

PRESETS_FILE = Path(__file__).with_name("presets.toml")
POSE_SOURCES = ("auto", "topic", "tf")
TIME_SOURCES = ("header", "record")
CAMERA_MODELS = ("pinhole", "opencv", "fisheye", "unknown")


@dataclass(frozen=True)
class LogPreset:
    """How one kind of robot log becomes Episodes (every field can be overridden with --set)."""

    dataset: str = "ros"
    # The logs' licence as their source states it (an SPDX id such as CC-BY-4.0, e.g. --set license=CC-BY-4.0):
    # recorded in each Episode's source.license, carried to the samples' manifest and dataset card.
    license: str = ""
    # Topics, tried in order (empty: discover by message type).
    pose_topics: tuple[str, ...] = ()
    image_topics: tuple[str, ...] = ()
    # When none of a role's listed topics is in a log: discover one by message type (the preset's lists
    # name each dataset's usual topics; poses then also fall back to /tf). Topics a user names with --set
    # are strict: the CLI turns that role's flag off.
    discover_pose_topics: bool = True
    discover_image_topics: bool = True
    pose_source: str = "auto"  # auto: a pose topic if there is one, else the TF chain; topic; tf
    tf_parent: str = "odom"
    tf_children: tuple[str, ...] = ("base_link", "base_footprint")
    require_images: bool = True  # False: an odometry-only trajectory (an Episode with no frames)
    camera_model: str = "pinhole"
    # Time.
    time_source: str = "header"  # header stamps; "record" uses bag receive time (also the automatic fallback)
    rate_hz: NonNegativeFloat = 4.0  # frames kept per second (the nearest image to each tick); 0 keeps every image
    pair_max_s: PositiveFloat = 0.1  # an image whose nearest pose is further away in time is dropped
    source_rate_hz: NonNegativeFloat = 0.0  # HDF5 / teleop logs without stamps: their nominal step rate
    # Splitting and filtering.
    max_gap_s: PositiveFloat = 0.5  # a longer hole in the poses ends a segment
    image_gap_s: PositiveFloat = 1.0  # a longer hole between kept images ends a segment
    max_speed_mps: PositiveFloat = 5.0  # a faster step between consecutive poses is a pose jump: split there
    jump_min_m: NonNegativeFloat = 0.3  # ... if it is also at least this long (ignores jitter at high pose rates)
    reverse_speed_mps: NonNegativeFloat = 0.15  # backing up faster than this ...
    reverse_min_s: PositiveFloat = 1.5  # ... for this long is sustained reversing: dropped, segments split around it
    stationary_speed_mps: NonNegativeFloat = 0.1  # slower than this for stationary_min_s: tagged `stationary` (kept)
    stationary_min_s: PositiveFloat = 1.0
    min_segment_s: NonNegativeFloat = 5.0  # shorter segments are dropped (counted)
    min_segment_m: NonNegativeFloat = 1.0  # segments that travel less are dropped (counted)
    zero_motion_m: NonNegativeFloat = 0.5  # a recording whose whole path is shorter fails with zero_motion
    collision_before_s: NonNegativeFloat = 2.0  # RECON: dropped window around each collision flag
    collision_after_s: NonNegativeFloat = 1.0
    yaw_offset_rad: float = 0.0  # added to every yaw (cameras mounted sideways, odometry frames rotated)
    # Images: 0 x 0 passes JPEG bytes through untouched; a size decodes, crops to aspect, resizes, encodes.
    image_width: int = 0
    image_height: int = 0
    crop_to_aspect: bool = True
    jpeg_quality: int = 90

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> ConfigError:
            return ConfigError(PRESETS_FILE.name, field, why)

        if self.pose_source not in POSE_SOURCES:
            raise bad("pose_source", f"'{self.pose_source}' is not one of {POSE_SOURCES}")
        if self.time_source not in TIME_SOURCES:
            raise bad("time_source", f"'{self.time_source}' is not one of {TIME_SOURCES}")
        if self.camera_model not in CAMERA_MODELS:
            raise bad("camera_model", f"'{self.camera_model}' is not one of {CAMERA_MODELS}")
        if self.rate_hz < 0 or self.source_rate_hz < 0:
            raise bad("rate_hz", "rates must be >= 0")
        for name in ("pair_max_s", "max_gap_s", "image_gap_s", "max_speed_mps", "reverse_min_s", "stationary_min_s"):
            if not getattr(self, name) > 0:  # NaN too
                raise bad(name, "must be > 0")
        if not self.max_gap_s <= MAX_GAP_S:  # what an Episode may declare (episode.MAX_GAP_S)
            raise bad("max_gap_s", f"must be <= {MAX_GAP_S:g} s")
        if self.image_width < 0 or self.image_height < 0:
            raise bad("image_width/image_height", "must be >= 0 (0 x 0 passes images through)")
        if not 1 <= self.jpeg_quality <= 100:
            raise bad("jpeg_quality", "must lie in [1, 100]")
        if not self.dataset.replace("_", "").isalnum() or self.dataset.lower() != self.dataset:
            raise bad("dataset", f"'{self.dataset}' must be lower-case letters, digits and _")


@cache
def presets() -> dict[str, LogPreset]:
    """The named presets of presets.toml."""
    try:
        raw = tomllib.loads(PRESETS_FILE.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(PRESETS_FILE, None, f"invalid TOML: {exc}") from exc
    known = {f.name for f in fields(LogPreset)}
    out = {}
    for name, table in raw.items():
        unknown = set(table) - known
        if unknown:
            raise ConfigError(PRESETS_FILE, f"{name}.{sorted(unknown)[0]}", "unknown preset field",
                              f"known: {', '.join(sorted(known))}")
        out[name] = replace(LogPreset(), **{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()})
    return out


PRESET_NAMES = ("scand_spot", "scand_jackal", "sacson", "recon", "citywalker_teleop", "generic")
