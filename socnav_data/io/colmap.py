"""pycolmap adapter (pinned pycolmap 4.2.1): SIFT extraction, sequential matching, incremental mapping.

    models = reconstruct(image_dir, names, work_dir, SfmOptions(...))

Every registered sub-model comes back (never only model 0), each with its cameras' poses, intrinsics,
sparse points and quality figures. Same frames and seed give the same model, bit for bit: images enter
the database in time order before extraction, RANSAC and the mapper are seeded, and matching and
mapping run on one thread (feature extraction, per image, may use several).

Defaults follow what was measured on 640x360 walking frames (see
issue 5): SIFT at first octave 0, at most 640 px and ~2,000 features; sequential matching with overlap
10 and no quadratic overlap; incremental mapping with a relaxed initialisation for forward motion
(`init_max_forward_motion` 1.0, `init_min_tri_angle` 4 degrees), without which forward-walking clips
often find no starting pair.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from ..config import NonNegativeInt, PositiveFloat, PositiveInt, Seed
from ..errors import ConfigError, SocnavError

log = logging.getLogger(__name__)


class SfmError(SocnavError):
    """Structure from motion failed (too few frames registered, no model)."""

    code = "sfm_failed"


CAMERA_PARAMS = {"PINHOLE": ("fx", "fy", "cx", "cy"), "SIMPLE_PINHOLE": ("f", "cx", "cy"),
                 "SIMPLE_RADIAL": ("f", "cx", "cy", "k")}


@dataclass(frozen=True)
class SfmOptions:
    max_image_size: PositiveInt = 640
    max_num_features: PositiveInt = 2000
    first_octave: int = 0
    sequential_overlap: PositiveInt = 10
    quadratic_overlap: bool = False
    loop_detection: bool = False  # loop closure in sequential matching: needs a COLMAP vocabulary-tree file
    vocab_tree_path: str | None = None
    init_max_forward_motion: PositiveFloat = 1.0
    init_min_tri_angle_deg: PositiveFloat = 4.0
    min_model_size: NonNegativeInt = 10  # sub-models with fewer registered frames are not returned
    num_threads: PositiveInt = 2  # feature extraction (per image: the same result for any count)
    mapper_threads: PositiveInt = 1  # incremental mapping: 1 keeps bundle adjustment's sums in one order (same bytes)
    seed: Seed = 0
    mapper: Literal["incremental", "global"] = "incremental"  # global (GLOMAP): slower and less reliable here, a retry
    camera: tuple[float, ...] | None = None  # the camera's parameters when known (held fixed); else estimated
    # of `camera`: PINHOLE fx,fy,cx,cy; SIMPLE_RADIAL f,cx,cy,k (an earlier estimate)
    camera_model: Literal["PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL"] = "PINHOLE"

    def __post_init__(self) -> None:
        if self.mapper not in ("incremental", "global"):
            raise ConfigError(None, "sfm.mapper", f"{self.mapper!r}: use incremental or global")
        if self.loop_detection and not (self.vocab_tree_path and Path(self.vocab_tree_path).is_file()):
            raise ConfigError(None, "sfm.vocab_tree_path", f"{self.vocab_tree_path!r} is not a file: loop detection needs one",
                              "download a COLMAP vocabulary tree (e.g. vocab_tree_flickr100K_words32K.bin) and set "
                              "sfm.vocab_tree_path, or leave sfm.loop_detection off")
        want = CAMERA_PARAMS.get(self.camera_model)
        if want is None:
            raise ConfigError(None, "sfm.camera_model", f"{self.camera_model!r}: use one of {', '.join(CAMERA_PARAMS)}")
        if self.camera is not None and (len(self.camera) != len(want) or self.camera[0] <= 0):
            raise ConfigError(None, "sfm.camera", f"{self.camera}: {self.camera_model} needs {','.join(want)} with a focal > 0")


@dataclass(frozen=True)
class Model:
    """One registered sub-model: per frame name (sorted, i.e. in time order) its world->camera rotation and
    camera centre (model units), the sparse points with the frames that see them, and the camera."""

    names: list[str]
    rotations: np.ndarray  # [N, 3, 3] world -> camera
    centres: np.ndarray  # [N, 3] camera centres
    points_xyz: np.ndarray  # [P, 3]
    point_images: list[list[int]] = field(repr=False, default_factory=list)  # per point, indices into names
    intrinsics: tuple[float, ...] = ()  # the camera's parameters as COLMAP estimated or was given
    camera_model: str = ""
    reprojection_error_px: float = 0.0


def reconstruct(image_dir: Path, names: list[str], work_dir: Path, opts: SfmOptions = SfmOptions(), *,
                map_seed: int | None = None) -> list[Model]:
    """Run SfM on `names` (files in `image_dir`, in time order); the registered sub-models, largest first.

    `opts.seed` seeds feature matching's RANSAC and, unless `map_seed` is given, the mapper.

    Features and matches are kept in `work_dir/database.db` and reused when the same frames are mapped
    again (a retry with another seed or mapper costs the mapping only). Raises `SfmError` when no model
    reaches `min_model_size` frames.
    """
    import pycolmap

    # COLMAP logs every image and bundle adjustment at INFO: shown only when this module's logger is at DEBUG (-v).
    pycolmap.logging.minloglevel = 0 if log.isEnabledFor(logging.DEBUG) else 1
    work_dir = Path(work_dir)
    db = _database(image_dir, names, work_dir, opts)
    seed = opts.seed if map_seed is None else map_seed
    sparse = work_dir / f"sparse_{opts.mapper}_{seed}"
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    pycolmap.set_random_seed(seed)  # RANSAC and the mapper draw from COLMAP's generator
    mapper = _incremental if opts.mapper == "incremental" else _global
    recs = mapper(db, image_dir, sparse, opts, seed)
    models = [_model(r) for r in recs.values()]
    models = sorted((m for m in models if len(m.names) >= opts.min_model_size), key=lambda m: (-len(m.names), m.names[0]))
    if not models:
        sizes = sorted((r.num_reg_images() for r in recs.values()), reverse=True)
        raise SfmError(image_dir, None, f"no model with >= {opts.min_model_size} of {len(names)} frames registered "
                       f"(sub-models: {sizes or 'none'}, {opts.mapper} mapper)", "too little texture or too fast motion for SfM")
    return models


def _reader(opts: SfmOptions):
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    if opts.camera is not None:
        reader.camera_model = opts.camera_model
        reader.camera_params = ",".join(f"{v:.10g}" for v in opts.camera)
    else:
        reader.camera_model = "SIMPLE_RADIAL"
    return reader


def _database(image_dir: Path, names: list[str], work_dir: Path, opts: SfmOptions) -> Path:
    """Features and verified matches of `names` in `work_dir/database.db` (built unless it holds exactly these)."""
    import pycolmap

    db = work_dir / "database.db"
    key = json.dumps({"names": list(names), "dir": str(image_dir), "features": [
        opts.max_image_size, opts.max_num_features, opts.first_octave, opts.sequential_overlap, opts.quadratic_overlap,
        opts.camera, opts.camera_model, opts.seed, opts.loop_detection, opts.vocab_tree_path]})
    if db.is_file() and (work_dir / "database.key").is_file() and (work_dir / "database.key").read_text() == key:
        return db
    if work_dir.exists():
        shutil.rmtree(work_dir)
    work_dir.mkdir(parents=True)
    pycolmap.set_random_seed(opts.seed)
    reader = _reader(opts)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = opts.max_image_size
    extraction.num_threads = opts.num_threads
    extraction.sift.max_num_features = opts.max_num_features
    extraction.sift.first_octave = opts.first_octave
    # Images enter the database in time order first: left to the extractor's threads, their ids (and so
    # the mapper's choices) would follow which thread finished first.
    pycolmap.Database.open(db).close()
    pycolmap.import_images(db, image_dir, camera_mode=pycolmap.CameraMode.SINGLE, image_names=list(names), options=reader)
    pycolmap.extract_features(db, image_dir, image_names=list(names), camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = opts.sequential_overlap
    pairing.quadratic_overlap = opts.quadratic_overlap
    if opts.loop_detection:
        pairing.loop_detection = True
        pairing.vocab_tree_path = str(opts.vocab_tree_path)
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = opts.seed  # otherwise two-view RANSAC seeds itself from the clock
    matching = pycolmap.FeatureMatchingOptions()
    # One matching thread: with two, the matches of some pairs came out differently from run to run
    # (measured: 2,378 against 2,375 points); the cost was 0.2 s of 5 s on 32 frames.
    matching.num_threads = 1
    pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing, verification_options=verification,
                              device=pycolmap.Device.cpu)
    (work_dir / "database.key").write_text(key)
    return db


def _incremental(db: Path, image_dir: Path, sparse: Path, opts: SfmOptions, seed: int):
    import pycolmap

    pipeline = _seeded(pycolmap.IncrementalPipelineOptions(), opts, seed)
    pipeline.mapper.init_max_forward_motion = opts.init_max_forward_motion
    pipeline.mapper.init_min_tri_angle = opts.init_min_tri_angle_deg
    if opts.camera is not None:
        _hold_intrinsics(pipeline, "ba_")
    return pycolmap.incremental_mapping(db, image_dir, sparse, options=pipeline)


def _seeded(pipeline, opts: SfmOptions, seed: int):
    """Either mapper's options seeded and on `mapper_threads` (1: the same bytes every run)."""
    pipeline.num_threads = opts.mapper_threads
    pipeline.random_seed = seed
    pipeline.mapper.random_seed = seed
    return pipeline


def _hold_intrinsics(options, prefix: str = "") -> None:
    """Given intrinsics stay fixed: the metric scale follows the focal length almost one for one, so a
    bundle adjustment drifting it would bias the scale."""
    for name in ("refine_focal_length", "refine_principal_point", "refine_extra_params"):
        setattr(options, prefix + name, False)


def _global(db: Path, image_dir: Path, sparse: Path, opts: SfmOptions, seed: int):
    import pycolmap

    pipeline = _seeded(pycolmap.GlobalPipelineOptions(), opts, seed)
    pipeline.mapper.num_threads = opts.mapper_threads
    if opts.camera is not None:
        _hold_intrinsics(pipeline.mapper.bundle_adjustment)
    return pycolmap.global_mapping(db, image_dir, sparse, options=pipeline)


def _model(rec) -> Model:
    order = sorted(rec.images.items(), key=lambda kv: kv[1].name)
    names = [im.name for _, im in order]
    index = {iid: k for k, (iid, _) in enumerate(order)}
    rots, centres = [], []
    for _, im in order:
        pose = im.cam_from_world()
        rots.append(np.asarray(pose.rotation.matrix()))
        centres.append(np.asarray(im.projection_center()))
    xyz, tracks = [], []
    for _, p in rec.points3D.items():
        xyz.append(np.asarray(p.xyz))
        tracks.append([index[el.image_id] for el in p.track.elements if el.image_id in index])
    cam = next(iter(rec.cameras.values()))
    return Model(names, np.asarray(rots), np.asarray(centres), np.asarray(xyz).reshape(-1, 3), tracks,
                 tuple(float(v) for v in cam.params), str(cam.model.name), float(rec.compute_mean_reprojection_error()))
