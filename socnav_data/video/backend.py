"""The reconstructor interface: frames in time order -> registered sub-models (`io.colmap.Model`).

    backend = get_backend("colmap")
    models = backend.reconstruct(image_dir, names, work_dir, attempt)

pycolmap (`ColmapBackend`) is the only implementation. A learned reconstructor run on a GPU elsewhere
(pi^3, VGGT, DPVO, ...) plugs in by returning the same `Model`s: cameras' world->camera rotations and
centres in one arbitrary-scale frame, sparse points with the frames that see them (the ground-plane scale
uses them), intrinsics and a reprojection error. Everything after (gravity, metric scale, quality
checks, chunk stitching) is backend-independent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

from ..errors import ConfigError
from ..io.colmap import Model, SfmOptions
from ..io.colmap import reconstruct as colmap_reconstruct


@dataclass(frozen=True)
class Attempt:
    """One try at a chunk: which mapper and seed (a retry changes one of them)."""

    mapper: str = "incremental"
    seed: int = 0  # the mapper's (features and matches keep the configured seed)

    @property
    def label(self) -> str:
        return f"{self.mapper}/seed{self.seed}"


class Reconstructor(Protocol):
    name: str

    def reconstruct(self, image_dir: Path, names: list[str], work_dir: Path, attempt: Attempt) -> list[Model]:
        """Sub-models of `names` (files in `image_dir`, time order), largest first; raises `SfmError`."""
        ...


@dataclass(frozen=True)
class ColmapBackend:
    """pycolmap SfM with `opts`; an attempt sets the mapper and seed (features and matches are reused)."""

    opts: SfmOptions
    name: str = "colmap"

    def reconstruct(self, image_dir: Path, names: list[str], work_dir: Path, attempt: Attempt) -> list[Model]:
        return colmap_reconstruct(image_dir, names, work_dir, replace(self.opts, mapper=attempt.mapper), map_seed=attempt.seed)


BACKENDS: dict[str, Callable[[SfmOptions], Reconstructor]] = {"colmap": ColmapBackend}


def register_backend(name: str, factory: Callable[[SfmOptions], Reconstructor]) -> None:
    """Make `factory(sfm_options)` the reconstructor of config `backend = name` (in this process)."""
    BACKENDS[name] = factory


def get_backend(name: str, opts: SfmOptions) -> Reconstructor:
    if name not in BACKENDS:
        raise ConfigError(None, "backend", f"{name!r}: known are {', '.join(sorted(BACKENDS))}",
                          "a GPU reconstructor implements video.backend.Reconstructor and calls register_backend")
    return BACKENDS[name](opts)
