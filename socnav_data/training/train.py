"""The training loop, top to bottom (STYLE.md 12, after nanoGPT's train.py): config, data, model, optimizer, one loop.

    train(spec, [dataset, ...], run_dir) -> TrainResult

- **Data**: one stream per (dataset, family) of the `train` split (`ShardDataset`, batched, one image
  size); each step draws its stream from the family weights with a generator seeded by (seed, step),
  so the order needs no state but the streams' positions.
- **Normalisation**: waypoint, goal and image (per channel) statistics of the training shards alone
  (`dataset_stats`, through `socnav_data.stats`: the train split of the weighted families), saved with
  the run and reused by `--init` (a fine-tuned model keeps the statistics it was trained with).
- **Optimisation**: AdamW (betas 0.9/0.95, weight decay 0.1 on matrices), linear warmup then cosine
  decay, gradient clipping, bf16 autocast where the device supports it (CUDA with bf16).
- **Determinism and exact resume**: every random draw of a step comes from generators seeded by
  (seed, step); a checkpoint (`checkpoints/step_NNNNNN/`: `model.safetensors`, `state.pt` with the
  optimizer and every stream's position) is all a resume needs, so 10 steps + resume + 10 steps gives
  the weights of 20 steps.
- **Records**: `metrics.jsonl` (a line per step), `curves.png`.
A NaN or infinite loss stops the run (`TrainingError`, naming the step and the batch's keys); the last
good checkpoint stays.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import DataLoader
from tqdm import tqdm

from ..config import NonNegativeFloat, NonNegativeInt, PositiveFloat, PositiveInt, Seed
from ..errors import SocnavError
from ..io.shards import read_columns
from ..manifest import read_manifest, write_json_atomic
from ..stats import IMAGE_FEATURE, compute_stats, merge_stats, normaliser
from .dataset import FAMILIES, ShardDataset
from .grpo import GRPOSpec, GRPOStep, MapIndex
from .model import ModelSpec, Normaliser, Policy, count_parameters

log = logging.getLogger(__name__)
_STREAM_SEED = {"video": 0, "sim": 1, "real": 2}  # a family's part of its stream's loader seed
CHECKPOINTS = "checkpoints"
LAST = "last_checkpoint.json"
RUN_RECORD = "run.json"
REFERENCE = "reference.safetensors"  # SAFE-GRPO: the action expert the stage started from (its KL anchor)


class TrainingError(SocnavError):
    """Training cannot start or go on (no data, a checkpoint that does not fit, a NaN loss)."""

    code = "training_failed"


@dataclass(frozen=True)
class OptimSpec:
    lr: PositiveFloat = 1e-3
    min_lr_ratio: NonNegativeFloat = 0.1  # cosine decay down to lr * this
    warmup_steps: NonNegativeInt = 20
    weight_decay: NonNegativeFloat = 0.1
    betas: tuple[NonNegativeFloat, NonNegativeFloat] = (0.9, 0.95)
    grad_clip: PositiveFloat = 1.0


@dataclass(frozen=True)
class FamilyWeights:
    """How often each family's batches are drawn (0: not used); within a family, by dataset size."""

    video: NonNegativeFloat = 1.0
    sim: NonNegativeFloat = 1.0
    real: NonNegativeFloat = 1.0


@dataclass(frozen=True)
class TrainSpec:
    model: ModelSpec = field(default_factory=ModelSpec)
    optim: OptimSpec = field(default_factory=OptimSpec)
    families: FamilyWeights = field(default_factory=FamilyWeights)
    steps: PositiveInt = 300
    batch_size: PositiveInt = 32
    image_height: PositiveInt = 80  # every observation is brought to this size (loader: crop to aspect, resize)
    image_width: PositiveInt = 112
    freeze: tuple[Literal["vision", "waypoints", "fusion", "action", "arrived"], ...] = ()
    arrived_weight: NonNegativeFloat = 0.1
    checkpoint_every: PositiveInt = 100
    keep_checkpoints: PositiveInt = 2
    num_workers: NonNegativeInt = 0  # loader processes per stream (0: in the training process)
    prefetch: bool = True  # num_workers 0: a thread reads the next batch while the model steps
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    seed: Seed = 0
    objective: Literal["imitation", "safe_grpo"] = "imitation"  # safe_grpo: RL on sim samples with maps (--maps)
    grpo: GRPOSpec = field(default_factory=GRPOSpec)


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    step: int  # steps done
    last_loss: float
    parameters: int
    samples_per_s: float
    resumed_from: int  # the step a resume started at (0: a fresh run)


# -- data ---------------------------------------------------------------------------------------------
class _Stream:
    """Endless batches of one family of one dataset, epoch after epoch, with its resumable position."""

    def __init__(self, root: Path, family: str, spec: TrainSpec, seed: int) -> None:
        self.name = f"{root.name}:{family}"
        self.ds = ShardDataset(root, "train", shuffle=True, seed=seed, families=(family,), batch_size=spec.batch_size,
                               batched=True, image_size=(spec.image_height, spec.image_width))
        self.samples = sum(n for _, _, n in self.ds.units)
        self.workers = spec.num_workers
        self.epoch, self.seen = 0, 0  # `seen`: samples of the current pass (a resumed pass counts from 0)
        self._it: Iterator[dict[str, Any]] | None = None
        # One loader for the whole run: persistent workers follow set_epoch/load_state_dict through the
        # dataset's shared state, so an epoch does not pay for starting processes again.
        self._loader = DataLoader(self.ds, batch_size=None, num_workers=self.workers,
                                  persistent_workers=self.workers > 0)
        # In-process loading: one thread reads (and decodes: simplejpeg and numpy release the GIL) the
        # next batch while the model steps. The position saved is that of the batches handed out (`seen`),
        # so a batch read ahead is simply read again after a resume.
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="prefetch") if spec.prefetch and not self.workers else None
        self._ahead: Future | None = None

    def _read(self) -> dict[str, Any] | None:
        """The next batch of the current pass, or None at its end."""
        assert self._it is not None
        return next(self._it, None)

    def next(self) -> dict[str, Any]:
        while True:
            if self._it is None:
                self.ds.set_epoch(self.epoch)
                self._it = iter(self._loader)
            ahead, self._ahead = self._ahead, None
            batch = ahead.result() if ahead is not None else self._read()
            if batch is None:
                self._it, self.epoch, self.seen = None, self.epoch + 1, 0
                continue
            self.seen += len(batch["key"])
            if self._pool is not None:
                self._ahead = self._pool.submit(self._read)
            return batch

    def _drop_ahead(self) -> None:
        if self._ahead is not None:
            self._ahead.result()  # let the read finish before the iterator goes away
            self._ahead = None

    def state(self) -> dict[str, Any]:
        return self.ds.state_dict(self.seen, num_workers=self.workers)

    def load(self, state: dict[str, Any]) -> None:
        self._drop_ahead()
        self.ds.load_state_dict(state)
        self.epoch, self.seen, self._it = int(state["epoch"]), 0, None

    def close(self) -> None:
        self._drop_ahead()
        if self._pool is not None:
            self._pool.shutdown(wait=True)


def _streams(spec: TrainSpec, data: list[Path]) -> tuple[list[_Stream], np.ndarray]:
    """The non-empty (dataset, family) streams of the train split and their draw probabilities."""
    streams: list[_Stream] = []
    for i, root in enumerate(data):
        manifest = read_manifest(root)
        fams = sorted({f["family"] for f in manifest["files"] if f["split"] == "train"})
        for fam in fams:
            if getattr(spec.families, fam, 0.0) > 0:
                s = _Stream(root, fam, spec, spec.seed * 1000 + i * 10 + _STREAM_SEED[fam])
                if s.samples:
                    streams.append(s)
    if not streams:
        raise TrainingError(None, "families", f"no training samples in {', '.join(map(str, data))} for the families "
                            f"weighted {asdict(spec.families)}", "check the datasets' train split and the family weights")
    per_family: dict[str, int] = {}
    for s in streams:
        fam = s.name.rsplit(":", 1)[1]
        per_family[fam] = per_family.get(fam, 0) + s.samples
    w = np.array([getattr(spec.families, s.name.rsplit(":", 1)[1]) * s.samples / per_family[s.name.rsplit(":", 1)[1]]
                  for s in streams])
    return streams, w / w.sum()


def dataset_stats(data: list[Path], families: tuple[str, ...] = FAMILIES) -> Normaliser:
    """The normaliser from the dataset statistics (`socnav_data.stats`) of the training shards alone
    (train split, the weighted families; several datasets merged exactly): waypoint and goal mean and
    std per component over valid entries (metres), image mean and std per channel on the stats' seeded
    subsample of o_t frames."""
    parts = []
    for root in data:
        train = [f["path"] for f in read_manifest(root)["files"] if f["split"] == "train" and f["family"] in families]
        if train:
            parts.append(compute_stats(root, files=train))
    stats = merge_stats(parts) if len(parts) > 1 else (parts[0] if parts else None)
    count = stats["features"]["future_xy_m"]["all"]["count"] if stats else 0
    if not count:
        raise TrainingError(None, None, "no training waypoints to compute statistics from")

    def pair(feature: str, floor: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        mean, std = normaliser(stats, feature)
        return tuple(round(float(v), 6) for v in mean), tuple(round(float(v), 6) for v in np.maximum(std, floor))

    xy_mean, xy_std = pair("future_xy_m", 1e-3)
    goal_mean, goal_std = pair("goal_xy_m", 1e-3)
    norm = {"xy_mean": xy_mean, "xy_std": xy_std, "goal_mean": goal_mean, "goal_std": goal_std}
    if stats["images"]["all"]["frames"]:
        norm["image_mean"], norm["image_std"] = pair(IMAGE_FEATURE, 1e-2)
    return Normaliser(**norm, extra={"waypoints": float(count), "samples": float(stats["rows"]["all"]),
                                     "image_frames": float(stats["images"]["all"]["frames"])})


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


# -- checkpoints --------------------------------------------------------------------------------------
def checkpoint_dir(path: Path) -> Path:
    """A checkpoint folder, or a run folder's last checkpoint."""
    path = Path(path)
    if (path / "model.safetensors").is_file():
        return path
    if (path / LAST).is_file():
        return path / json.loads((path / LAST).read_text())["path"]
    raise TrainingError(path, None, "is neither a checkpoint folder (model.safetensors) nor a run folder with a checkpoint",
                        "pass RUN/checkpoints/step_NNNNNN or a run folder that `socnav train` wrote")


def load_weights(model: Policy, ckpt: Path) -> None:
    """Weights of a checkpoint into `model`; `TrainingError` naming the first key that does not fit."""
    try:
        weights = load_file(str(Path(ckpt) / "model.safetensors"))
    except (OSError, RuntimeError, ValueError) as exc:
        raise TrainingError(ckpt, "model.safetensors", f"cannot read: {exc}") from exc
    own = model.state_dict()
    for key, t in own.items():
        if key not in weights:
            raise TrainingError(ckpt, key, "missing from the checkpoint: it comes from another model",
                                "use a checkpoint of the same model kind and size (its run.json says which)")
        if tuple(weights[key].shape) != tuple(t.shape):
            raise TrainingError(ckpt, key, f"shape {tuple(weights[key].shape)} in the checkpoint, {tuple(t.shape)} "
                                "in this model: another model shape", "set the same model.* sizes as the checkpoint's run")
    if extra := sorted(set(weights) - set(own)):
        raise TrainingError(ckpt, extra[0], f"{len(extra)} weight(s) this model does not have: another model kind")
    model.load_state_dict(weights)


def _save(run_dir: Path, model: Policy, opt: torch.optim.Optimizer, step: int, streams: list[_Stream],
          keep: int) -> None:
    """Checkpoint `step` atomically (a temporary folder renamed), point `last_checkpoint.json` at it,
    and keep the `keep` newest."""
    root = run_dir / CHECKPOINTS
    name = f"step_{step:06d}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}, str(tmp / "model.safetensors"))
    torch.save({"step": step, "optimizer": opt.state_dict(), "streams": [s.state() for s in streams]}, tmp / "state.pt")
    shutil.rmtree(root / name, ignore_errors=True)
    tmp.rename(root / name)
    write_json_atomic(run_dir / LAST, {"path": f"{CHECKPOINTS}/{name}", "step": step})
    for old in sorted(p for p in root.glob("step_*") if p.is_dir())[:-keep]:
        shutil.rmtree(old)


# -- schedule -----------------------------------------------------------------------------------------
def learning_rate(o: OptimSpec, step: int, steps: int) -> float:
    """Linear warmup over `warmup_steps`, then cosine decay to `lr * min_lr_ratio` at `steps`."""
    if step < o.warmup_steps:
        return o.lr * (step + 1) / o.warmup_steps
    progress = (step - o.warmup_steps) / max(1, steps - o.warmup_steps)
    return o.lr * (o.min_lr_ratio + (1 - o.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def _autocast(spec: TrainSpec, device: torch.device) -> tuple[bool, torch.dtype]:
    """bf16 autocast where the device supports it ("auto": CUDA with bf16; CPU bf16 is slower than fp32 here)."""
    if spec.precision == "fp32":
        return False, torch.float32
    if device.type == "cuda" and torch.cuda.is_bf16_supported():
        return True, torch.bfloat16
    return spec.precision == "bf16", torch.bfloat16


def _step_seed(seed: int, step: int) -> int:
    return (seed * 1_000_003 + step * 7919 + 1) % (2**63)


# -- the loop -----------------------------------------------------------------------------------------
def train(spec: TrainSpec, data: list[Path], run_dir: Path, *, device: str = "cpu", init: Path | None = None,
          stop_after: int | None = None, progress: bool = True, maps: list[Path] | None = None) -> TrainResult:
    """Train (or resume) the policy of `spec` on the `train` split of `data` into `run_dir`.

    Args:
        spec: the run's config (its model, optimiser, family weights, steps ...).
        data: sample datasets (folders with `_manifest.json`).
        run_dir: the run folder: resumed from its last checkpoint when it has one.
        device: "cpu" or "cuda" (or "cuda:N").
        init: a checkpoint (or run folder) whose weights and statistics start a fresh run (`--init`).
        stop_after: stop (with a checkpoint) once this many steps are done: an interruption on purpose.
        maps: SAFE-GRPO (`objective` safe_grpo): the maps the samples were rendered on (map files, by
            their map id), whose distance transforms the social reward reads.

    Returns:
        TrainResult with the steps done and the last loss.
    """
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrainingError(None, "--device", "cuda asked for but no CUDA device is available", "use --device cpu")
    torch.manual_seed(spec.seed)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    resume = (run_dir / LAST).is_file()
    if resume:
        norm = normaliser_of(run_dir)
    elif init is not None:
        norm = normaliser_of(checkpoint_dir(init).parents[1])
    else:
        norm = dataset_stats(data)
    model = Policy(spec.model, norm)
    if init is not None and not resume:
        load_weights(model, checkpoint_dir(init))
    model.freeze(spec.freeze)
    model.to(dev)
    streams, probs = _streams(spec, data)
    grpo = _grpo_setup(spec, data, run_dir, model, init, resume, maps or [], dev) if spec.objective == "safe_grpo" else None
    opt = torch.optim.AdamW(model.parameter_groups(spec.optim.weight_decay), lr=spec.optim.lr, betas=spec.optim.betas)
    start = 0
    if resume:
        ckpt = checkpoint_dir(run_dir)
        load_weights(model, ckpt)
        state = torch.load(ckpt / "state.pt", map_location=dev, weights_only=True)
        opt.load_state_dict(state["optimizer"])
        if len(state["streams"]) != len(streams):
            raise TrainingError(ckpt, "streams", f"saved with {len(state['streams'])} data streams, this run has "
                                f"{len(streams)}: the datasets changed", "rerun with the same DATA, or --overwrite")
        for s, st in zip(streams, state["streams"], strict=True):
            s.load(st)
        start = int(state["step"])
        _truncate_metrics(run_dir / "metrics.jsonl", start)
    else:
        write_json_atomic(run_dir / RUN_RECORD, {"spec": asdict(spec), "normaliser": asdict(norm),
                                                 "parameters": count_parameters(model),
                                                 "data": [str(p) for p in data],
                                                 "streams": [{"name": s.name, "samples": s.samples, "p": round(float(p), 6)}
                                                             for s, p in zip(streams, probs, strict=True)]})
    use_amp, amp_dtype = _autocast(spec, dev)
    end = spec.steps if stop_after is None else min(spec.steps, stop_after)
    bar = tqdm(total=spec.steps, initial=start, desc="train", unit="step", disable=None if progress else True, leave=False)
    metrics = open(run_dir / "metrics.jsonl", "a")  # noqa: SIM115 (closed in finally)
    last_loss, t0, samples = float("nan"), time.perf_counter(), 0
    try:
        model.train()
        for step in range(start, end):
            lr = learning_rate(spec.optim, step, spec.steps)
            for g in opt.param_groups:
                g["lr"] = lr
            pick = int(np.random.default_rng([spec.seed, step]).choice(len(streams), p=probs))
            batch = to_device(streams[pick].next(), dev)
            gen = torch.Generator(device=dev).manual_seed(_step_seed(spec.seed, step))
            figures: dict[str, float] = {}
            if grpo is None:
                with torch.autocast(dev.type, dtype=amp_dtype, enabled=use_amp):
                    out = model.loss(batch, gen, spec.arrived_weight)
                grad_norm = _update(model, opt, out["loss"], spec, run_dir, step, streams[pick].name, batch)
            else:  # rollouts and advantages once, then `inner_steps` clipped updates on them
                with torch.autocast(dev.type, dtype=amp_dtype, enabled=use_amp):
                    rl = GRPOStep(model, grpo[0], batch, spec.grpo, grpo[1], gen)
                    out, grad_norm = {"loss": torch.zeros(())}, 0.0  # a batch without a map sample: no update
                    for _ in range(spec.grpo.inner_steps if rl.contexts else 0):
                        out = rl.loss()
                        grad_norm = _update(model, opt, out["loss"], spec, run_dir, step, streams[pick].name, batch)
                figures = rl.figures()
            last_loss = float(out["loss"].detach())
            samples += len(batch["key"])
            rate = samples / max(time.perf_counter() - t0, 1e-9)
            row = {"step": step + 1, "loss": round(last_loss, 6),
                   **{k: round(float(v.detach()), 6) for k, v in out.items() if k != "loss"}, **figures,
                   "lr": lr, "grad_norm": round(grad_norm, 4), "stream": streams[pick].name, "samples_per_s": round(rate, 1)}
            metrics.write(json.dumps(row) + "\n")
            bar.update(1)
            bar.set_postfix(loss=f"{last_loss:.3f}")
            if (step + 1) % spec.checkpoint_every == 0 or step + 1 == end:
                metrics.flush()
                _save(run_dir, model, opt, step + 1, streams, spec.keep_checkpoints)
    finally:
        metrics.close()
        bar.close()
        for s in streams:
            s.close()
    rate = samples / max(time.perf_counter() - t0, 1e-9)  # before the curves are drawn: the loop's own rate
    done = max(end, start)
    from ..plots import training_curves

    training_curves(run_dir / "metrics.jsonl", run_dir / "curves.png")
    return TrainResult(run_dir, done, last_loss, count_parameters(model), rate, start)


def _update(model: Policy, opt: torch.optim.Optimizer, loss: torch.Tensor, spec: TrainSpec, run_dir: Path, step: int,
            stream: str, batch: dict[str, Any]) -> float:
    """One optimiser step on `loss` (gradients clipped); a NaN or infinite loss stops the run. Returns the
    gradient norm before clipping."""
    if not torch.isfinite(loss):
        keys = batch["key"][:8]
        raise TrainingError(run_dir, "loss", f"{float(loss.detach())} at step {step} (batch of {stream}: "
                            f"{', '.join(keys)}{' ...' if len(batch['key']) > 8 else ''})",
                            "the last good checkpoint is kept; lower optim.lr or check these samples")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), spec.optim.grad_clip))
    opt.step()
    return grad_norm


def _grpo_setup(spec: TrainSpec, data: list[Path], run_dir: Path, model: Policy, init: Path | None, resume: bool,
                maps: list[Path], dev: torch.device) -> tuple[torch.nn.Module, MapIndex]:
    """SAFE-GRPO's reference action expert (frozen; saved in the run so a resume keeps the same one) and
    its maps; `TrainingError` when the run cannot be SAFE-GRPO (no flow policy, nothing to start from, no
    sample with a map, a map missing)."""
    import copy

    from ..sim.maps import load_map

    if spec.model.kind != "flow":
        raise TrainingError(None, "model.kind", "SAFE-GRPO explores through the flow's SDE: it needs model.kind=flow")
    if init is None and not resume:
        raise TrainingError(None, "--init", "SAFE-GRPO refines a trained policy, it does not train one from scratch",
                            "pass --init RUN (a pretrain or finetune run of the same model)")
    ids = _map_ids(data, spec)
    if not ids:
        raise TrainingError(None, "map_id", f"no training sample of the weighted families in {', '.join(map(str, data))} "
                            "carries a map (SAFE-GRPO's rewards need one)",
                            "train on sim samples rendered with socnav render (their map_id column)")
    if not maps:
        raise TrainingError(None, "--maps", f"the samples were rendered on map(s) {', '.join(sorted(ids))}: pass them",
                            "--maps PATH (the map each was planned and rendered on)")
    index = MapIndex([load_map(Path(p)) for p in maps])
    missing = sorted(ids - set(index.maps))
    if missing:
        raise TrainingError(None, "--maps", f"no map given for map id(s) {', '.join(missing)} (given: "
                            f"{', '.join(sorted(index.maps))})", "pass every map the samples were rendered on")
    reference = copy.deepcopy(model.action)
    path = run_dir / REFERENCE
    if resume and path.is_file():
        reference.load_state_dict(load_file(str(path)))
    else:
        save_file({k: v.detach().contiguous().cpu() for k, v in reference.state_dict().items()}, str(path))
    reference.to(dev).eval()
    for p in reference.parameters():
        p.requires_grad_(False)
    return reference, index


def _map_ids(data: list[Path], spec: TrainSpec) -> set[str]:
    """Map ids of the train samples of the families the run draws from."""
    ids: set[str] = set()
    for root in data:
        for f in read_manifest(root)["files"]:
            if f["split"] == "train" and getattr(spec.families, f["family"], 0.0) > 0:
                try:
                    ids |= {i for i in read_columns(root / f["path"], ["map_id"])["map_id"] if i}
                except (KeyError, SocnavError, ValueError):
                    continue  # a shard written before the map columns: no map
    return ids


def _truncate_metrics(path: Path, step: int) -> None:
    """Keep the metric lines of the steps a resumed checkpoint holds (later ones were lost with the run)."""
    if not path.is_file():
        return
    keep = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= step]
    path.write_text("".join(line + "\n" for line in keep))


def normaliser_of(run_dir: Path) -> Normaliser:
    """The statistics a run was trained with (its run.json)."""
    rec = run_record(run_dir)["normaliser"]
    return Normaliser(**{k: tuple(v) if isinstance(v, list) else v for k, v in rec.items()})


def run_record(run_dir: Path) -> dict[str, Any]:
    """A run's `run.json` (spec, statistics, data), or `TrainingError`."""
    path = Path(run_dir) / RUN_RECORD
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise TrainingError(run_dir, RUN_RECORD, f"cannot read: {exc}", "pass a folder written by socnav train") from exc
