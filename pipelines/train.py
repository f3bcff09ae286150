"""Stage `train`: sample datasets -> a trained waypoint policy (checkpoints, metrics, curves) in a run folder.

    run(cfg, [dataset, ...], run_dir) -> StageResult

The run folder is its own cache: `run.json` (the frozen config, the data, the statistics) says what
it is; a rerun with the same config resumes from the last checkpoint (or is up to date when all steps
are done), another config needs `overwrite`. Every DATA folder must be a dataset that validates.
Presets follow the paper's staged training (Training Details): `pretrain` (video + sim, everything
trains), `finetune` (real; vision, waypoint encoder and fusion frozen: only the action expert and the
arrived head train; start it with `--init` from a pretrain run), `safe_grpo` (sim samples rendered from
maps; only the action expert trains, by SAFE-GRPO: `--init` from a finetune or pretrain run and `--maps`
the maps they were rendered on), and model sizes `tiny` (< 1 M parameters, minutes on 2 cores) and
`small` (~8 M), plus `regression`, the plain baseline head.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import asdict, replace
from pathlib import Path

from socnav_data.errors import OutputExistsError, UnsafeOutputError, ValidationFailed
from socnav_data.manifest import read_manifest
from socnav_data.schemas import POINT_GOAL_KINDS
from socnav_data.training.model import ModelSpec
from socnav_data.training.train import (
    LAST,
    REFERENCE,
    RUN_RECORD,
    FamilyWeights,
    TrainingError,
    TrainSpec,
    run_record,
    train,
)
from socnav_data.validate import validate

from ._stage import StageResult, guarded_output

STAGE = "train"
Config = TrainSpec
log = logging.getLogger(__name__)

SMALL_MODEL = ModelSpec(d_model=256, heads=8, fusion_layers=4, action_layers=4, cnn_channels=(32, 64, 128, 256))
PRESETS: dict[str, TrainSpec] = {
    "tiny": TrainSpec(),
    "small": TrainSpec(model=SMALL_MODEL, image_height=160, image_width=224, steps=2000,
                       optim=replace(TrainSpec().optim, lr=3e-4)),
    "regression": TrainSpec(model=ModelSpec(kind="regression")),
    "pretrain": TrainSpec(families=FamilyWeights(video=1.0, sim=1.0, real=0.0)),
    "finetune": TrainSpec(families=FamilyWeights(video=0.0, sim=0.0, real=1.0), freeze=("vision", "waypoints", "fusion"),
                          optim=replace(TrainSpec().optim, lr=3e-4, warmup_steps=10)),
    # The paper's stage 3 on D_sim: 8 contexts x 8 rollouts a step; a small learning rate, as its 5e-7 at scale.
    "safe_grpo": TrainSpec(objective="safe_grpo", families=FamilyWeights(video=0.0, sim=1.0, real=0.0),
                           freeze=("vision", "waypoints", "fusion", "arrived"), steps=100, batch_size=8,
                           checkpoint_every=50, optim=replace(TrainSpec().optim, lr=1e-4, warmup_steps=5)),
}


def _check_data(data: list[Path], images: str, progress: bool) -> None:
    """Every DATA folder a point-goal dataset that validates (`images`: what validate checks of images)."""
    for root in data:
        manifest = read_manifest(root)  # a typed error naming the folder when it has none
        if manifest.get("kind") not in POINT_GOAL_KINDS:
            raise TrainingError(root, "kind", f"holds {manifest.get('kind')!r} records, not point-goal samples",
                                "pass folders written by socnav build-samples")
        if images != "skip":
            report = validate(root, images=images, progress=progress)
            if not report.ok:
                raise ValidationFailed(root, report.problems)


def run(cfg: TrainSpec, data: list[Path], run_dir: Path, *, device: str = "cpu", init: Path | None = None,
        overwrite: bool = False, check_images: str = "none", stop_after: int | None = None,
        progress: bool = True, maps: list[Path] | None = None) -> StageResult:
    """Train into `run_dir` (locked for the run); resumes a run of the same config.

    Args:
        cfg: the training config (a preset with overrides).
        data: sample datasets; each is validated first (`check_images`: "decode", "header", "none" for
            the image checks, or "skip" for no validation at all).
        init: a checkpoint or run whose weights start this run (staged training).
        overwrite: replace a run made with another config.
        stop_after: stop after this many steps (checkpointed; a rerun goes on).
        maps: SAFE-GRPO: the map files the samples were rendered on (their map ids).
    """
    run_dir = Path(run_dir)
    data = [Path(p) for p in data]
    maps = [Path(p) for p in maps or []]
    with guarded_output(run_dir, [*data, *([Path(init)] if init else []), *maps]):
        _check_data(data, check_images, progress)
        done = _existing(cfg, run_dir, overwrite)
        if done is not None:
            return StageResult(STAGE, run_dir, True, {"steps": done},
                               f"train (up to date): steps={done}/{cfg.steps} -> {run_dir}")
        res = train(cfg, data, run_dir, device=device, init=Path(init) if init else None, stop_after=stop_after,
                    progress=progress, maps=maps)
    resumed = f" resumed_from={res.resumed_from}" if res.resumed_from else ""
    summary = (f"train: steps={res.step}/{cfg.steps} loss={res.last_loss:.4f} params={res.parameters:,} "
               f"samples_per_s={res.samples_per_s:.1f}{resumed} -> {run_dir} (curves.png, metrics.jsonl)")
    log.info(summary)
    return StageResult(STAGE, run_dir, False, {"steps": res.step, "loss": res.last_loss}, summary, resumed=res.resumed_from)


def _existing(cfg: TrainSpec, run_dir: Path, overwrite: bool) -> int | None:
    """Steps of a finished run of this config (up to date), else None to train (fresh or resumed).

    A folder that no train run wrote is never replaced; a run of another config only with `overwrite`.
    """
    if not run_dir.exists() or not any(run_dir.iterdir()):
        return None
    if not (run_dir / RUN_RECORD).is_file():
        raise UnsafeOutputError(run_dir, None, "exists and no train run wrote it (no run.json): not replacing it",
                                f"pick another --out, or look at what it holds and remove it by hand (rm -r '{run_dir}')")
    rec = run_record(run_dir)
    same = json.loads(json.dumps(rec["spec"])) == json.loads(json.dumps(asdict(cfg)))
    if not same:
        if not overwrite:
            raise OutputExistsError(run_dir, None, "is a run of another config", "pass --overwrite or pick another --out")
        _clear(run_dir)
        return None
    if (run_dir / LAST).is_file():
        step = int(json.loads((run_dir / LAST).read_text())["step"])
        if step >= cfg.steps and not overwrite:
            return step
        if overwrite:
            _clear(run_dir)
    return None


RUN_ENTRIES = {RUN_RECORD, LAST, REFERENCE, "metrics.jsonl", "curves.png", "checkpoints"}  # what `train` writes in a run


def _clear(run_dir: Path) -> None:
    """Remove a run for `overwrite`; refused (`UnsafeOutputError`) when it holds anything a run does not
    write, such as a user's notes or an evaluation folder put inside it."""
    foreign = sorted(p.name for p in run_dir.iterdir() if p.name not in RUN_ENTRIES)
    if foreign:
        raise UnsafeOutputError(run_dir, None, f"holds {', '.join(foreign[:5])}, which no train run writes: not replacing it",
                                f"move them out of {run_dir} and rerun")
    shutil.rmtree(run_dir)
