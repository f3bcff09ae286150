"""Stage `report` (`socnav report DATASET --out report.html`): a samples dataset -> one self-contained HTML page.

    run(dataset_dir, out_path=None, *, seed=0, episodes=(), progress=True) -> StageResult

The page a reviewer reads before training (`socnav_data.report` says what it shows and how it reads the
shards). Always rewritten (it is cheap, and the dataset may have gained a `stats.json`); written to a
temporary name and renamed. The same dataset and seed give the same bytes.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path

from socnav_data.manifest import samples_manifest
from socnav_data.report import write_report

from ._stage import StageResult

STAGE = "report"
REPORT_NAME = "report.html"
log = logging.getLogger(__name__)


def run(dataset_dir: Path, out_path: Path | None = None, *, seed: int = 0, episodes: Sequence[Path] = (),
        max_rows_plotted: int = 200, progress: bool = True) -> StageResult:
    """Write the HTML report of a point-goal samples dataset.

    Args:
        dataset_dir: a build-samples output folder (`_manifest.json` + shards).
        out_path: the HTML file to write (default `dataset_dir/report.html`).
        seed: seeds which samples the trajectory plots and the observation grid show.
        episodes: optional Episode folders (or folders of them) for the scale records' uncertainty.
        max_rows_plotted: samples per family in the top-down trajectory plot.

    Returns:
        StageResult (out_dir = the report's folder) with counts samples, families, bytes and the path.
        Raises `NotASamplesDatasetError` (naming what to point at) for another kind of folder.
    """
    dataset_dir = Path(dataset_dir)
    out = Path(out_path) if out_path is not None else dataset_dir / REPORT_NAME
    log.info("report config: %s", json.dumps({"seed": seed, "max_rows_plotted": max_rows_plotted,
                                              "episodes": [str(p) for p in episodes]}))
    manifest = samples_manifest(dataset_dir)  # refuse another kind of folder before reading anything
    start = time.monotonic()
    write_report(dataset_dir, out, seed=seed, episodes=episodes, max_rows_plotted=max_rows_plotted, progress=progress)
    size = out.stat().st_size
    c = manifest["counts"]
    counts = {"samples": c["total"], "families": len(c.get("by_family", {})), "bytes": size, "path": str(out)}
    summary = (f"{STAGE}: samples={c['total']} families={counts['families']} skipped_inputs={len(manifest['skipped'])} "
               f"-> {out} ({size / 1e6:.1f} MB, {time.monotonic() - start:.1f} s)")
    log.info(summary)
    return StageResult(STAGE, out.parent, False, counts, summary, manifest)
