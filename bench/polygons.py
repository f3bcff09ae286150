"""Benchmark: polygon import + validation throughput against shapely's own validity check alone.

    .venv/bin/python bench/polygons.py [--images N] [--polygons-per-image K] [--repeats R]

Same polygons, one process: LabelMe files read, labels mapped, vertices shifted into the schema's pixel
centres and every check of import-polygons run (`cog.annotations`: read_annotations + check_images, the
problems found with their messages; the shapely screen batched over all files), against
`shapely.is_valid` alone on the already parsed vertex arrays (vectorised, and one `Polygon(...).is_valid`
each). About a tenth of the polygons are bad (bow-ties, outside the image) so the problem path is
measured too. Last, the whole stage (`import_polygons.run`: + frames.json, JPEG checks, shards,
manifest) on the same files, for scale.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipelines import import_polygons  # noqa: E402
from socnav_data.cog.annotations import check_images, find_annotation_files, read_annotations  # noqa: E402
from socnav_data.cog.selection import Candidate, frames_index  # noqa: E402
from socnav_data.io.images import encode_jpeg  # noqa: E402
from socnav_data.io.polygons import shapely_validity  # noqa: E402
from socnav_data.manifest import write_json_atomic  # noqa: E402

W, H = 640, 480
LABELS = ("sidewalk", "Crosswalk", "road", "lawn", "non_traversable", "plaza")


def star(rng: np.random.Generator, n: int) -> np.ndarray:
    """A simple star-shaped polygon of n vertices inside the image (tool coordinates)."""
    cx, cy, r = rng.uniform(120, W - 120), rng.uniform(120, H - 120), rng.uniform(20, 110)
    a = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = r * rng.uniform(0.5, 1.0, n)
    return np.round(np.stack([cx + rad * np.cos(a), cy + rad * np.sin(a)], axis=1), 2)


def make_inputs(root: Path, images: int, per_image: int, seed: int = 0) -> list[np.ndarray]:
    """LabelMe files (and a task folder: frames.json + small JPEGs) in `root`; the polygons written."""
    rng = np.random.default_rng(seed)
    (root / "ann").mkdir(parents=True)
    (root / "task" / "images").mkdir(parents=True)
    jpeg = encode_jpeg(np.full((H, W, 3), 128, np.uint8), quality=50)
    polys, cands = [], []
    for i in range(images):
        fid = f"bench_{i:06d}"
        shapes = []
        for k in range(per_image):
            xy = star(rng, int(rng.integers(6, 25)))
            if rng.random() < 0.05:
                xy[[0, 2]] = xy[[2, 0]]  # a bow-tie
            elif rng.random() < 0.05:
                xy[0] += (W, 0)  # outside the image
            polys.append(xy)
            shapes.append({"label": LABELS[(i + k) % len(LABELS)], "points": xy.tolist(), "group_id": None,
                           "description": "", "shape_type": "polygon", "flags": {}})
        (root / "ann" / f"{fid}.json").write_text(json.dumps({"version": "5.5.0", "flags": {}, "shapes": shapes,
                                                               "imagePath": f"../images/{fid}.jpg", "imageData": None,
                                                               "imageHeight": H, "imageWidth": W}))
        (root / "task" / "images" / f"{fid}.jpg").write_bytes(jpeg)
        cands.append(Candidate(fid, "bench", f"rec_{i % 10}", "bench", i, "frame", i, W, H, ("episode", "", i), None))
    write_json_atomic(root / "task" / "frames.json", frames_index(cands))
    return polys


def ours(root: Path) -> tuple[int, int]:
    """(polygons read and checked, problems found): the import path without its I/O of images and shards."""
    images, problems = read_annotations(find_annotation_files([root / "ann"]))
    for _, found in check_images([(ann, W, H) for ann in images], 256):
        problems += found
    return sum(len(ann.polygons) for ann in images), len(problems)


def best(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=2000)
    ap.add_argument("--polygons-per-image", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-polygons-"))
    try:
        polys = make_inputs(tmp, args.images, args.polygons_per_image)
        t_ours, (n, n_problems) = best(lambda: ours(tmp), args.repeats)
        t_vec, valid = best(lambda: shapely_validity(polys), args.repeats)
        t_loop, _ = best(lambda: shapely_validity(polys, vectorised=False), args.repeats)
        t0 = time.perf_counter()
        res = import_polygons.run(import_polygons.PRESETS["lenient"], [tmp / "ann"], tmp / "task", tmp / "out", progress=False)
        t_stage = time.perf_counter() - t0
        assert n == len(polys) and res.manifest["stats"]["polygons"] + res.manifest["stats"]["polygons_dropped"] <= n
        rates = {"import + validation (parse, map, shift, check)": n / t_ours,
                 "shapely is_valid alone, vectorised": n / t_vec,
                 "shapely is_valid alone, one Polygon each": n / t_loop,
                 "whole stage run() (+ JPEG checks, shards, manifest)": n / t_stage}
        print(f"{args.images} LabelMe files, {n} polygons ({int((~valid).sum())} invalid for shapely, "
              f"{n_problems} problems found by the import)")
        for name, rate in rates.items():
            print(f"{name:54s} {rate:10.0f} polygons/s")
        ours_rate = rates["import + validation (parse, map, shift, check)"]
        print(f"import + validation / shapely is_valid alone: {ours_rate / rates['shapely is_valid alone, vectorised']:.2f}x "
              f"(vectorised), {ours_rate / rates['shapely is_valid alone, one Polygon each']:.2f}x (one each)")
        return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
