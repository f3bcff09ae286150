"""Benchmark: the trainer on synthetic walks: throughput against its parts, learning, overfitting, peak memory.

    .venv/bin/python bench/train.py [--quick] [--episodes 48] [--steps 3000] [--workers 0,1,2] [--threads N]
                                    [--target-workers N] [--only throughput,learning,overfit,memory] [--workdir DIR]

One run, one dataset: `--episodes` synthetic walks (`socnav_data/synthetic.py`, family "sim", 224x160
frames at 5 Hz; each walk its own recording, with its own stop and turn) of `--seconds` each, through
`build_samples` at `--rate-hz` anchors per second, split 70/10/20 by recording. Everything uses the
`tiny` preset of `pipelines/train.py` (80x112 observations, batches of 32) unless said otherwise:

1. Throughput, best of `--repeats`, interleaved so that a busy moment hits all three alike:
   (a) the loader alone: the trainer's own data stream (`_Stream`: `ShardDataset`, batched, same image
       size, `DataLoader` with the same `num_workers`, epoch after epoch) handing out batches;
   (b) the model alone: the loop's step (loss, backward, clipping, AdamW) on batches already in memory;
   (c) `train()` itself, its steady rate from its own `metrics.jsonl` (the first `WARMUP` steps, the
       final checkpoint and the curves left out).
   Target: (c) >= 0.9x the slower of (a) and (b), at the preset's `num_workers` (`--target-workers`);
   the other worker counts of `--workers` are measured beside it (no target) to show which setting
   meets it, and `--threads` sets torch's threads for all three (e.g. `--threads 1 --workers 1`: one
   core for the model, one for the loader worker). With `num_workers=0` the loader runs between the
   steps, so (c) cannot beat 1/(1/a + 1/b) ("serial bound", printed).
2. Learning: `train()` for `--steps` steps, the last checkpoint predicted on the test split
   (`pipelines.evaluate.predict`/`score`) and its MAOE table printed beside the constant-velocity and
   straight-to-goal baselines. Target: MAOE "All" <= 0.85x the better baseline's.
3. Overfit: one fixed batch of 32, the tiny flow model, `--overfit-steps` steps of the loop's optimiser
   (fresh noise and flow times every step, as in training; the preset's AdamW, warmup and cosine
   decay over those steps). The flow (main) loss on the batch, measured after training over 16 fixed
   noise draws, must fall below `--overfit-target` (0.1; it starts near 3, the variance of the
   velocity target: the part near flow time 1 is the slow one to fit, so it approaches 0 slowly).
4. Memory: peak RSS (VmHWM) of a fresh child process running `train()` (tiny preset, `--rss-steps`
   steps) against the same child's after its imports. No target.

`--quick` (a few episodes, a few steps) only checks the mechanics: every figure is printed, no target
applies. Exit 1 when a target is missed. Everything is written into a temp folder, removed at the end.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _checks import peak_rss_kib, report, run_child  # noqa: E402

WARMUP = 5  # steps (and batches) left out of every rate: first-call allocations, worker start
PRESET = "tiny"


def _spec(**kw):
    from pipelines.train import PRESETS

    return replace(PRESETS[PRESET], **kw)


# -- data ------------------------------------------------------------------------------------------------
def _walk(i: int, seconds: float):
    """Walk i: its own stop (when, how long) and turn (when, how far, which way is the walk's own draw)."""
    from socnav_data.synthetic import WalkSpec

    rng = np.random.default_rng([7, i])
    stop_at = float(rng.uniform(4.0, max(5.0, 0.6 * seconds)))
    stop_for = float(rng.uniform(2.0, 6.0))
    turn_for = float(rng.uniform(3.0, 7.0))
    turn_at = float(rng.uniform(4.0, max(5.0, seconds - turn_for - 4.0)))
    if turn_at < stop_at + stop_for + 1.0 and turn_at + turn_for > stop_at - 1.0:  # not while stopping
        after = stop_at + stop_for + 2.0
        turn_at = after if after + turn_for < seconds else max(1.0, stop_at - turn_for - 2.0)
    return WalkSpec(duration_s=seconds, stop_at_s=stop_at, stop_for_s=stop_for, turn_at_s=turn_at, turn_for_s=turn_for,
                    turn_rad=float(rng.uniform(np.pi / 4, 3 * np.pi / 4)))


def _split_spec(recordings: list[str]):
    """70/10/20 by recording, with the first split seed that gives train and test recordings."""
    from socnav_data.splits import SplitSpec, split_of

    for seed in range(200):
        spec = SplitSpec(0.7, 0.1, 0.2, seed=seed)
        splits = [split_of(r, spec) for r in recordings]
        if splits.count("train") >= max(1, len(recordings) // 2) and "test" in splits:
            return spec
    raise AssertionError("no split seed gives train and test recordings")


def make_dataset(tmp: Path, episodes: int, seconds: float, rate_hz: float) -> tuple[Path, dict, float]:
    from pipelines import build_samples
    from socnav_data.synthetic import make_episode

    t = time.perf_counter()
    recs = [f"rec_{i:03d}" for i in range(episodes)]
    for i, rec in enumerate(recs):
        make_episode(tmp / "episodes", f"walk_{i:03d}", seed=i, spec=_walk(i, seconds), recording_id=rec)
    base = build_samples.PRESETS["default"]
    cfg = replace(base, samples=replace(base.samples, sample_rate_hz=rate_hz), splits=_split_spec(recs))
    res = build_samples.run(cfg, [tmp / "episodes"], tmp / "samples", progress=False)
    return tmp / "samples", res.counts, time.perf_counter() - t


# -- 1. throughput ---------------------------------------------------------------------------------------
def loader_rate(data: Path, workers: int, batches: int) -> float:
    """Samples/s of the trainer's own stream (`_Stream`) handing out `batches` batches after WARMUP."""
    from socnav_data.training.train import FAMILIES, _Stream

    stream = _Stream(data, "sim", _spec(num_workers=workers), FAMILIES.index("sim"))
    for _ in range(WARMUP):
        stream.next()
    n, t = 0, time.perf_counter()
    for _ in range(batches):
        n += len(stream.next()["key"])
    return n / (time.perf_counter() - t)


def _optimiser(model, spec):
    import torch

    return torch.optim.AdamW(model.parameter_groups(spec.optim.weight_decay), lr=spec.optim.lr, betas=spec.optim.betas)


def compute_rate(data: Path, steps: int) -> float:
    """Samples/s of the loop's step alone (learning rate, loss, backward, clipping, AdamW, the loss read
    back) on 8 batches already in memory, after WARMUP steps."""
    import torch

    from socnav_data.training.model import Policy
    from socnav_data.training.train import FAMILIES, _step_seed, _Stream, dataset_stats, learning_rate

    spec = _spec()
    stream = _Stream(data, "sim", spec, FAMILIES.index("sim"))
    batches = [stream.next() for _ in range(8)]
    torch.manual_seed(spec.seed)
    model = Policy(spec.model, dataset_stats([data]))
    opt = _optimiser(model, spec)
    model.train()
    n, t = 0, 0.0
    for step in range(WARMUP + steps):
        if step == WARMUP:
            n, t = 0, time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = learning_rate(spec.optim, step, spec.steps)
        batch = batches[step % len(batches)]
        out = model.loss(batch, torch.Generator().manual_seed(_step_seed(spec.seed, step)), spec.arrived_weight)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        float(torch.nn.utils.clip_grad_norm_(model.parameters(), spec.optim.grad_clip))
        opt.step()
        float(out["loss"].detach())
        n += len(batch["key"])
    return n / (time.perf_counter() - t)


def steady_rate(metrics: Path, skip: int = WARMUP) -> float:
    """Samples/s between step `skip` and the last step, from the loop's cumulative `samples_per_s`
    (step k ends at k * batch / rate_k after the loop's start)."""
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    if len(rows) <= skip:
        raise ValueError(f"{metrics}: {len(rows)} steps, need more than {skip}")
    batch = _spec().batch_size
    ends = [r["step"] * batch / r["samples_per_s"] for r in rows]
    return (rows[-1]["step"] - rows[skip - 1]["step"]) * batch / (ends[-1] - ends[skip - 1])


def train_rate(data: Path, workers: int, steps: int, run_dir: Path) -> tuple[float, float]:
    """(steady samples/s of `train()` from its metrics, samples/s it reports for the whole call)."""
    from socnav_data.training.train import train

    shutil.rmtree(run_dir, ignore_errors=True)
    spec = _spec(num_workers=workers, steps=WARMUP + steps, checkpoint_every=WARMUP + steps)
    res = train(spec, [data], run_dir, progress=False)
    rate = steady_rate(run_dir / "metrics.jsonl")
    shutil.rmtree(run_dir, ignore_errors=True)
    return rate, res.samples_per_s


def throughput(data: Path, args, tmp: Path, checks: list, quick: bool) -> None:
    preset_workers = _spec().num_workers
    target_workers = preset_workers if args.target_workers is None else args.target_workers
    workers = sorted({preset_workers, target_workers, *(int(w) for w in args.workers.split(","))})
    steps = args.throughput_steps
    best: dict[str, float] = {}
    for _ in range(args.repeats):
        best["compute"] = max(best.get("compute", 0.0), compute_rate(data, steps))
        for w in workers:
            best[f"loader{w}"] = max(best.get(f"loader{w}", 0.0), loader_rate(data, w, steps))
            rate, whole = train_rate(data, w, steps, tmp / "run-throughput")
            if rate > best.get(f"train{w}", 0.0):
                best[f"train{w}"], best[f"whole{w}"] = rate, whole
    b = best["compute"]
    print(f"throughput ({PRESET} preset, batches of {_spec().batch_size}, {_spec().image_height}x{_spec().image_width}, "
          f"{steps} steps after {WARMUP}, best of {args.repeats}; samples/s):")
    print(f"  (b) model step alone, batches in memory: {b:8.1f}")
    for w in workers:
        a, c = best[f"loader{w}"], best[f"train{w}"]
        slower = "loader" if a < b else "model"
        print(f"  num_workers={w}{' (preset)' if w == preset_workers else ''}: (a) loader alone {a:8.1f}; (c) train() "
              f"{c:8.1f} (whole call incl. final checkpoint + curves: {best[f'whole{w}']:.1f}); serial bound "
              f"1/(1/a+1/b) {1 / (1 / a + 1 / b):.1f}; slower part: {slower}")
        ratio = c / min(a, b)
        label = f"train / min(loader, model), num_workers={w}{' (preset)' if w == preset_workers else ''}"
        checks.append((label, ratio, ">= 0.9", None if quick or w != target_workers else ratio >= 0.9))


# -- 2. learning -----------------------------------------------------------------------------------------
def learning(data: Path, args, tmp: Path, checks: list, quick: bool) -> None:
    from pipelines.evaluate import load_policy, predict, score
    from socnav_data.training.metrics import markdown_table
    from socnav_data.training.train import train

    run_dir = tmp / "run-learning"
    spec = _spec(steps=args.steps, checkpoint_every=args.steps)
    t = time.perf_counter()
    res = train(spec, [data], run_dir, progress=False)
    train_s = time.perf_counter() - t
    t = time.perf_counter()
    model, spec_, _ = load_policy(run_dir)
    cols = predict(model, spec_, [data], "test", "cpu", False)
    metrics = score(cols)
    eval_s = time.perf_counter() - t
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    tail = rows[-min(50, len(rows)):]
    print(f"learning: {args.steps} steps ({args.steps * spec.batch_size} samples) in {train_s:.0f} s "
          f"({steady_rate(run_dir / 'metrics.jsonl'):.1f} samples/s steady), {res.parameters:,} parameters; loss "
          f"{rows[0]['loss']:.3f} -> {np.mean([r['loss'] for r in tail]):.3f} (main {np.mean([r['main'] for r in tail]):.3f}, "
          f"mean of the last {len(tail)} steps); test split: {len(cols['key'])} samples, {metrics['samples']} scored, "
          f"predicted and scored in {eval_s:.1f} s")
    results = {"model (tiny)": metrics, **metrics["baselines"]}
    print()
    print(markdown_table(results))
    m = metrics["maoe_deg"]["all"]
    base = min(v for v in (metrics["baselines"]["constant_velocity"]["maoe_deg"]["all"],
                           metrics["baselines"]["straight_to_goal"]["maoe_deg"]["all"]) if v is not None)
    ratio = m / base if m is not None and base else float("nan")
    checks.append(("MAOE all, model / better baseline", ratio, "<= 0.85", None if quick else ratio <= 0.85))
    checks.append(("MAOE all, model, deg", m if m is not None else float("nan"), "", None))
    checks.append(("MAOE all, better baseline, deg", base, "", None))


# -- 3. overfit ------------------------------------------------------------------------------------------
def overfit(data: Path, args, checks: list, quick: bool) -> None:
    import torch

    from socnav_data.training.dataset import ShardDataset
    from socnav_data.training.model import Policy
    from socnav_data.training.train import dataset_stats, learning_rate

    spec = _spec()
    ds = ShardDataset(data, "train", shuffle=True, seed=0, batch_size=32, batched=True,
                      image_size=(spec.image_height, spec.image_width))
    batch = next(iter(ds))
    torch.manual_seed(0)
    model = Policy(spec.model, dataset_stats([data]))
    opt = _optimiser(model, spec)

    def flow_loss() -> float:
        """Main loss in eval mode, the mean over 16 fixed noise draws."""
        model.eval()
        with torch.no_grad():
            v = np.mean([float(model.loss(batch, torch.Generator().manual_seed(10_000 + k))["main"]) for k in range(16)])
        model.train()
        return float(v)

    start = flow_loss()
    steps = args.overfit_steps
    optim = replace(spec.optim, warmup_steps=min(spec.optim.warmup_steps, steps // 10))
    t = time.perf_counter()
    losses = []
    for step in range(steps):
        for g in opt.param_groups:
            g["lr"] = learning_rate(optim, step, steps)
        out = model.loss(batch, torch.Generator().manual_seed(step), spec.arrived_weight)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), spec.optim.grad_clip)
        opt.step()
        losses.append(float(out["main"].detach()))
    secs = time.perf_counter() - t
    end = flow_loss()
    model.eval()
    xy, p_arr = model.predict(batch, torch.Generator().manual_seed(1))
    mask = batch["future_mask"].numpy()
    err = np.linalg.norm(xy.numpy() - batch["future_xy_m"].numpy(), axis=-1)[mask]
    arrived_ok = float(((p_arr.numpy() >= 0.5) == batch["goal_arrived"].numpy()).mean())
    print(f"overfit: one batch of {len(batch['key'])}, {steps} steps in {secs:.0f} s; flow (main) loss, eval mode over 16 "
          f"noise draws: {start:.4f} -> {end:.4f} ({end / start:.4f}x); last 10 training steps {np.mean(losses[-10:]):.4f}; "
          f"predicted waypoints (5 Euler steps): mean error {err.mean():.3f} m, max {err.max():.3f} m; arrived "
          f"{100 * arrived_ok:.0f} % right")
    checks.append(("overfit: flow (main) loss after", end, f"< {args.overfit_target}",
                   None if quick else end < args.overfit_target))
    checks.append(("overfit: flow (main) loss after / before", end / start, "", None))
    checks.append(("overfit: mean waypoint error on the batch, m", float(err.mean()), "", None))


# -- 4. memory -------------------------------------------------------------------------------------------
def child_main(data: Path, run_dir: Path, steps: int) -> int:
    from socnav_data.training.train import train

    start_kib = peak_rss_kib()  # interpreter + torch + the trainer's imports
    t = time.perf_counter()
    res = train(_spec(steps=steps, checkpoint_every=steps), [data], run_dir, progress=False)
    print(json.dumps({"start_kib": start_kib, "peak_kib": peak_rss_kib(), "seconds": time.perf_counter() - t,
                      "steps": res.step}))
    return 0


def memory(data: Path, args, tmp: Path, checks: list) -> None:
    out = tmp / "run-rss"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(data), str(out), "--rss-steps", str(args.rss_steps)]
    res = run_child(cmd + (["--threads", str(args.threads)] if args.threads else []), out)
    print(f"memory: train() {res['steps']} steps ({PRESET} preset, num_workers={_spec().num_workers}) in a fresh process: "
          f"peak RSS {res['peak_kib'] / 1024:.0f} MiB, {res['start_kib'] / 1024:.0f} MiB after the imports "
          f"({res['seconds']:.1f} s)")
    checks.append(("peak RSS, tiny training run, MiB", res["peak_kib"] / 1024, "", None))
    checks.append(("peak RSS, training beyond the imports, MiB", (res["peak_kib"] - res["start_kib"]) / 1024, "", None))


# -- main ------------------------------------------------------------------------------------------------
QUICK = {"episodes": 4, "seconds": 24.0, "steps": 12, "throughput_steps": 6, "repeats": 1, "workers": "0",
         "overfit_steps": 12, "rss_steps": 3}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: checks the mechanics, no target applies")
    ap.add_argument("--episodes", type=int, default=48, help="synthetic walks, each its own recording")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each walk")
    ap.add_argument("--rate-hz", type=float, default=1.0, help="sample anchors per second (build_samples)")
    ap.add_argument("--steps", type=int, default=3000, help="steps of the learning run")
    ap.add_argument("--throughput-steps", type=int, default=60, help="timed steps (batches) per throughput measurement")
    ap.add_argument("--repeats", type=int, default=2, help="best of this many throughput measurements")
    ap.add_argument("--workers", default="0,1,2", help="num_workers of the data stream to measure (the preset's always)")
    ap.add_argument("--target-workers", type=int, default=None,
                    help="the num_workers the throughput target applies to (default: the preset's)")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's, one per core)")
    ap.add_argument("--overfit-steps", type=int, default=600)
    ap.add_argument("--overfit-target", type=float, default=0.1,
                    help="flow (main) loss on the fixed batch after (it starts near 3: the variance of target - noise)")
    ap.add_argument("--rss-steps", type=int, default=60, help="steps of the training run whose peak RSS is measured")
    ap.add_argument("--only", default="throughput,learning,overfit,memory", help="which parts to run")
    ap.add_argument("--workdir", type=Path, default=None, help="where to write (a temp folder inside it)")
    ap.add_argument("--child", nargs=2, type=Path, metavar=("DATA", "RUN"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.child:
        return child_main(args.child[0], args.child[1], args.rss_steps)
    if args.quick:
        for k, v in QUICK.items():
            setattr(args, k, v)
    logging.disable(logging.WARNING)
    if args.workdir is not None:
        args.workdir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-train-", dir=args.workdir))
    checks: list = []
    parts = args.only.split(",")
    try:
        import torch

        t0 = time.perf_counter()
        data, counts, build_s = make_dataset(tmp, args.episodes, args.seconds, args.rate_hz)
        print(f"{'quick mode: mechanics only, no target applies. ' if args.quick else ''}data: {args.episodes} synthetic "
              f"walks of {args.seconds:.0f} s (224x160 frames at 5 Hz), {args.rate_hz:g} anchor/s: {counts['total']} "
              f"samples {counts['by_split']}, built in {build_s:.1f} s; torch {torch.__version__}, "
              f"{torch.get_num_threads()} threads")
        if "throughput" in parts:
            throughput(data, args, tmp, checks, args.quick)
        if "learning" in parts:
            learning(data, args, tmp, checks, args.quick)
        if "overfit" in parts:
            overfit(data, args, checks, args.quick)
        if "memory" in parts:
            memory(data, args, tmp, checks)
        print(f"total {time.perf_counter() - t0:.0f} s")
        return report(checks, 56, "9.3f")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
