"""Stage `evaluate`: a trained run + sample datasets -> CityWalker MAOE by scenario, baselines, predictions.

    run(run_dir, [dataset, ...], out_dir, split="test") -> StageResult

Every sample of the split is predicted (the run's last checkpoint; flow sampling from noise seeded by
the sample's position in the split, so predictions are the same run to run), then scored by
`training.metrics.evaluate_predictions` beside the constant-velocity and straight-to-goal baselines,
computed by the same code. Writes `metrics.json`, `table.md`, `predictions.parquet` (key, pred_xy_m,
true_xy_m, arrived_pred, categories) and `_manifest.json`, into a staging folder renamed into place.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import DataLoader

from socnav_data.categories import categories_of
from socnav_data.config import check_config
from socnav_data.io.shards import read_columns
from socnav_data.manifest import (
    MANIFEST_NAME,
    inputs_digest,
    read_manifest,
    sha256_file,
    sha256_text,
    write_json_atomic,
    write_manifest,
)
from socnav_data.sim.maps import load_map
from socnav_data.training.dataset import ShardDataset
from socnav_data.training.grpo import MapIndex, social_metrics
from socnav_data.training.metrics import constant_velocity, evaluate_predictions, markdown_table, straight_to_goal
from socnav_data.training.model import Policy
from socnav_data.training.train import (
    TrainingError,
    TrainSpec,
    checkpoint_dir,
    load_weights,
    normaliser_of,
    run_record,
    to_device,
)

from ._stage import StageResult, commit_output, existing_output, guarded_output, partial_dir

STAGE = "evaluate"
log = logging.getLogger(__name__)
BATCH = 64


def load_policy(run_dir: Path, device: str = "cpu") -> tuple[Policy, TrainSpec, Path]:
    """The policy of a run's last checkpoint (eval mode), its spec and the checkpoint folder."""
    rec = run_record(run_dir)
    spec = check_config(TrainSpec, rec["spec"])
    model = Policy(spec.model, normaliser_of(run_dir))
    ckpt = checkpoint_dir(run_dir)
    load_weights(model, ckpt)
    return model.to(torch.device(device)).eval(), spec, ckpt


def predict(model: Policy, spec: TrainSpec, data: list[Path], split: str, device: str, progress: bool) -> dict[str, Any]:
    """Predictions and the columns the metrics need, for every sample of `split` in file order."""
    cols: dict[str, list[Any]] = {k: [] for k in ("key", "pred", "arrived", "future_xy_m", "future_mask", "goal_xy_m",
                                                  "goal_arrived", "history_xy_m", "history_mask", "history_stamp_ns",
                                                  "future_stamp_ns", "tags", "map_id", "map_pose")}
    dev = torch.device(device)
    n = 0
    for root in data:
        ds = ShardDataset(root, split, shuffle=False, batch_size=BATCH, batched=True,
                          image_size=(spec.image_height, spec.image_width))
        tags = _tags(root, split)
        for batch in DataLoader(ds, batch_size=None, num_workers=0):
            # One generator per batch, seeded by its position: the same predictions whatever the device or run.
            gen = torch.Generator(device=dev).manual_seed(1_000_003 + n)
            xy, p_arrived = model.predict(to_device(batch, dev), gen)
            cols["key"] += batch["key"]
            cols["tags"] += [tags[k] for k in batch["key"]]
            cols["map_id"] += batch["map_id"]
            cols["map_pose"].append(batch["map_pose"].numpy())
            cols["pred"].append(xy.cpu().numpy())
            cols["arrived"].append(p_arrived.cpu().numpy())
            for name in ("future_xy_m", "future_mask", "goal_xy_m", "goal_arrived", "history_xy_m", "history_mask",
                         "history_stamp_ns", "future_stamp_ns"):
                cols[name].append(batch[name].numpy())
            n += len(batch["key"])
    if not n:
        raise TrainingError(None, "--split", f"no {split} samples in {', '.join(map(str, data))}",
                            "evaluate another split, or build the dataset with that split's share above 0")
    return {k: (v if k in ("key", "tags", "map_id") else np.concatenate(v)) for k, v in cols.items()}


def _tags(root: Path, split: str) -> dict[str, list[str]]:
    """key -> tags of a split's samples (a light column read on its own)."""
    out: dict[str, list[str]] = {}
    for f in read_manifest(root)["files"]:
        if f["split"] == split:
            c = read_columns(root / f["path"], ["key", "tags"])
            out.update(zip(c["key"], c["tags"], strict=True))
    return out


def score(c: dict[str, Any]) -> dict[str, Any]:
    """Metrics of the model and of both baselines on the same samples."""
    args = (c["future_xy_m"], c["future_mask"], c["goal_xy_m"], c["tags"])
    cv = constant_velocity(c["history_xy_m"], c["history_mask"], c["history_stamp_ns"], c["future_stamp_ns"])
    sg = straight_to_goal(c["goal_xy_m"], c["history_xy_m"], c["history_mask"], c["history_stamp_ns"], c["future_stamp_ns"])
    out = evaluate_predictions(c["pred"], *args, arrived_pred=c["arrived"], arrived_true=c["goal_arrived"])
    out["baselines"] = {"constant_velocity": evaluate_predictions(cv, *args),
                        "straight_to_goal": evaluate_predictions(sg, *args)}
    return out


def _round(obj: Any) -> Any:
    """Floats at 6 decimals: the metrics file is read by people and diffed between runs."""
    if isinstance(obj, float):
        return round(obj, 6)
    if isinstance(obj, dict):
        return {k: _round(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round(v) for v in obj]
    return obj


def run(run_dir: Path, data: list[Path], out_dir: Path, *, split: str = "test", device: str = "cpu",
        overwrite: bool = False, progress: bool = True, maps: list[Path] | None = None) -> StageResult:
    """Evaluate the last checkpoint of `run_dir` on `split` of `data` into `out_dir` (locked). With `maps`
    (the maps sim samples were rendered on), `metrics.json` also holds `social`: SAFE-GRPO's rewards, the
    clearance of the predicted waypoints and their share on traversable cells, for samples with a map."""
    run_dir, out_dir, data = Path(run_dir), Path(out_dir), [Path(p) for p in data]
    maps = [Path(p) for p in maps or []]
    with guarded_output(out_dir, [run_dir, *data, *maps]):
        model, spec, ckpt = load_policy(run_dir, device)
        inputs = [{"id": f"checkpoint:{ckpt.name}", "sha256": sha256_file(ckpt / "model.safetensors")}]
        inputs += [{"id": f"data:{i}:{p.name}", "sha256": sha256_file(p / MANIFEST_NAME)} for i, p in enumerate(data)]
        inputs += [{"id": f"map:{i}:{p.name}", "sha256": sha256_file(p)} for i, p in enumerate(maps)]
        digest = inputs_digest(inputs)
        config = {"split": split, "run": run_dir.name}
        chash = sha256_text(json.dumps(config, sort_keys=True))
        done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE)
        if done is not None:
            return StageResult(STAGE, out_dir, True, done["counts"], _summary(done["stats"]["metrics"], True, out_dir), done)
        cols = predict(model, spec, data, split, device, progress)
        metrics = score(cols)
        if maps:
            index = MapIndex([load_map(p) for p in maps])
            metrics["social"] = social_metrics(cols["pred"].astype(np.float64), cols["future_xy_m"].astype(np.float64),
                                               cols["map_id"], cols["map_pose"], index)
        metrics = _round(metrics)
        staging = partial_dir(out_dir)
        staging.mkdir(parents=True, exist_ok=True)
        cats = categories_of(cols["tags"], cols["future_xy_m"], cols["future_mask"], cols["goal_xy_m"])
        table = pa.table({
            "key": pa.array(cols["key"], pa.string()),
            "pred_xy_m": pa.array(cols["pred"].astype(np.float32).tolist(), pa.list_(pa.list_(pa.float32(), 2), 5)),
            "true_xy_m": pa.array(cols["future_xy_m"].astype(np.float32).tolist(), pa.list_(pa.list_(pa.float32(), 2), 5)),
            "arrived_pred": pa.array((cols["arrived"] >= 0.5).tolist(), pa.bool_()),
            "categories": pa.array(cats, pa.list_(pa.string())),
        })
        pq.write_table(table, staging / "predictions.parquet", compression="zstd")
        results = {"model": metrics, **metrics["baselines"]}
        (staging / "table.md").write_text(f"# {run_dir.name} on {split} ({metrics['samples']} scored samples)\n\n"
                                          + markdown_table(results) + "\n")
        write_json_atomic(staging / "metrics.json", metrics)
        files = [{"path": name, "sha256": sha256_file(staging / name), "bytes": (staging / name).stat().st_size,
                  "samples": len(cols["key"])} for name in ("metrics.json", "predictions.parquet", "table.md")]
        manifest = {"stage": STAGE, "kind": "evaluation.v1", "config": config, "config_hash": chash, "inputs": inputs,
                    "inputs_digest": digest, "files": files, "counts": {"total": len(cols["key"])}, "skipped": [],
                    "stats": {"metrics": {"maoe_all": metrics["maoe_deg"]["all"], "maoe_mean": metrics["maoe_deg"]["mean"],
                                          "cv_all": metrics["baselines"]["constant_velocity"]["maoe_deg"]["all"],
                                          "sg_all": metrics["baselines"]["straight_to_goal"]["maoe_deg"]["all"],
                                          "scored": metrics["samples"], "social": metrics.get("social")}}}
        write_manifest(staging, manifest)
        commit_output(staging, out_dir)
    summary = _summary(manifest["stats"]["metrics"], False, out_dir)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest)


def _summary(m: dict[str, Any], skipped: bool, out_dir: Path) -> str:
    def f(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f}"

    head = "evaluate (up to date)" if skipped else "evaluate"
    social = m.get("social")
    extra = (f"; social ({social['samples']} with a map): reward={social['reward_total']:.3f} (expert "
             f"{social['reward_total_expert']:.3f}) clearance={social['clearance_m']:.2f} m (expert "
             f"{social['clearance_expert_m']:.2f}) on traversable={100 * social['on_traversable']:.1f}%") if social else ""
    return (f"{head}: scored={m['scored']} MAOE all={f(m['maoe_all'])} mean={f(m['maoe_mean'])} deg "
            f"(constant velocity {f(m['cv_all'])}, straight to goal {f(m['sg_all'])}){extra} -> {out_dir / 'table.md'}")
