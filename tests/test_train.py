"""The trainer and the evaluation stage on shards built here: exact resume, staged training, bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from cli.main import main
from pipelines import build_samples, evaluate
from pipelines import train as train_stage
from socnav_data.errors import OutputExistsError, SocnavError, ValidationFailed
from socnav_data.splits import SplitSpec, split_of
from socnav_data.training.model import ModelSpec, Normaliser, Policy, count_parameters
from socnav_data.training.train import TrainingError, TrainSpec, learning_rate

# Small and fast: 48x64 observations, a few steps.
SPEC = dataclasses.replace(train_stage.PRESETS["tiny"], image_height=48, image_width=64, batch_size=8, steps=6,
                           checkpoint_every=3, optim=dataclasses.replace(TrainSpec().optim, warmup_steps=2))


def _splits_with_train_and_val() -> SplitSpec:
    for seed in range(200):
        spec = SplitSpec(0.5, 0.5, 0.0, seed=seed)
        if {split_of("rec_a", spec), split_of("rec_b", spec)} == {"train", "val"}:
            return spec
    raise AssertionError("no seed puts the two recordings in train and val")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, episodes_dir) -> Path:
    out = tmp_path_factory.mktemp("train_data") / "ds"
    cfg = dataclasses.replace(build_samples.PRESETS["small"], splits=_splits_with_train_and_val())
    build_samples.run(cfg, [episodes_dir], out, progress=False)
    return out


def test_model_sizes_match_the_presets():
    assert count_parameters(Policy(train_stage.PRESETS["tiny"].model, Normaliser())) < 1_000_000
    assert 5_000_000 < count_parameters(Policy(train_stage.PRESETS["small"].model, Normaliser())) < 15_000_000
    assert train_stage.PRESETS["tiny"].model.flow_steps == 5


def test_schedule_warms_up_then_decays():
    o = TrainSpec().optim
    lrs = [learning_rate(o, s, 100) for s in range(100)]
    assert lrs[0] == pytest.approx(o.lr / o.warmup_steps) and max(lrs) == pytest.approx(o.lr)
    assert lrs[-1] == pytest.approx(o.lr * o.min_lr_ratio, rel=0.01)


def test_resume_is_exact(tmp_path, dataset):
    straight = train_stage.run(SPEC, [dataset], tmp_path / "a", progress=False)
    assert straight.counts["steps"] == 6
    train_stage.run(SPEC, [dataset], tmp_path / "b", stop_after=3, progress=False)
    resumed = train_stage.run(SPEC, [dataset], tmp_path / "b", progress=False)
    assert resumed.resumed == 3
    a = (tmp_path / "a" / "checkpoints" / "step_000006" / "model.safetensors").read_bytes()
    b = (tmp_path / "b" / "checkpoints" / "step_000006" / "model.safetensors").read_bytes()
    assert a == b  # 3 steps + resume + 3 steps = 6 steps, to the byte
    lines = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2, 3, 4, 5, 6]
    assert (tmp_path / "a" / "curves.png").stat().st_size > 1000
    assert train_stage.run(SPEC, [dataset], tmp_path / "a", progress=False).skipped  # up to date
    with pytest.raises(OutputExistsError, match="another config"):
        train_stage.run(dataclasses.replace(SPEC, seed=1), [dataset], tmp_path / "a", progress=False)


def test_a_fixed_batch_is_learnt(tmp_path, dataset):
    """Flow loss on one repeated batch falls to a small share of where it started."""
    from socnav_data.training.dataset import ShardDataset
    from socnav_data.training.train import dataset_stats

    ds = ShardDataset(dataset, "train", shuffle=False, batch_size=16, batched=True, image_size=(48, 64))
    batch = next(iter(ds))
    torch.manual_seed(0)
    model = Policy(ModelSpec(), dataset_stats([dataset]))
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for step in range(150):
        out = model.loss(batch, torch.Generator().manual_seed(step))
        opt.zero_grad()
        out["main"].backward()
        opt.step()
        losses.append(float(out["main"].detach()))
    assert sum(losses[-10:]) / 10 < 0.2 * sum(losses[:10]) / 10, (losses[:3], losses[-3:])


def test_staged_finetune_trains_only_the_action_expert(tmp_path, dataset):
    pre = train_stage.run(SPEC, [dataset], tmp_path / "pre", progress=False)
    fine_cfg = dataclasses.replace(train_stage.PRESETS["finetune"], image_height=48, image_width=64, batch_size=8,
                                   steps=3, checkpoint_every=3)
    fine_cfg = dataclasses.replace(fine_cfg, families=dataclasses.replace(fine_cfg.families, sim=1.0))  # the test data is sim
    train_stage.run(fine_cfg, [dataset], tmp_path / "fine", init=pre.out_dir, progress=False)
    from safetensors.torch import load_file

    a = load_file(str(tmp_path / "pre" / "checkpoints" / "step_000006" / "model.safetensors"))
    b = load_file(str(tmp_path / "fine" / "checkpoints" / "step_000003" / "model.safetensors"))
    for key in a:
        same = torch.equal(a[key], b[key])
        frozen = key.startswith(("vision.", "waypoints.", "fusion.", "fusion_embed."))
        assert same == frozen or (not frozen and same and "norm" in key), key


def test_init_from_another_model_shape_is_refused(tmp_path, dataset):
    pre = train_stage.run(SPEC, [dataset], tmp_path / "pre", progress=False)
    other = dataclasses.replace(SPEC, model=dataclasses.replace(SPEC.model, d_model=32))
    with pytest.raises(TrainingError, match=r"shape .* another model shape"):
        train_stage.run(other, [dataset], tmp_path / "x", init=pre.out_dir, progress=False)


def test_nan_loss_stops_naming_the_step_and_keeps_the_last_good_checkpoint(tmp_path, dataset):
    blowup = dataclasses.replace(SPEC, steps=40, checkpoint_every=1, optim=dataclasses.replace(SPEC.optim, lr=1e9, grad_clip=1e12,
                                                                                              warmup_steps=0))
    with pytest.raises(TrainingError, match=r"at step (\d+) \(batch of ds:sim: ") as info:
        train_stage.run(blowup, [dataset], tmp_path / "nan", progress=False)
    step = int(str(info.value).split("at step ")[1].split()[0])
    last = json.loads((tmp_path / "nan" / "last_checkpoint.json").read_text())
    assert last["step"] == step  # steps 1..step were finite and saved; the bad one was not


def test_bad_data_folders_are_refused(tmp_path, dataset, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["train", str(tmp_path / "empty"), "--out", str(tmp_path / "r"), "-q"]) == 1
    assert "manifest missing" in capsys.readouterr().err
    broken = tmp_path / "broken"
    import shutil

    shutil.copytree(dataset, broken)
    shard = next(broken.rglob("*.parquet"))
    shard.write_bytes(shard.read_bytes()[:-100])
    with pytest.raises(ValidationFailed):
        train_stage.run(SPEC, [broken], tmp_path / "r2", progress=False)
    with pytest.raises(SocnavError, match="cuda asked for"):
        if torch.cuda.is_available():
            pytest.skip("a CUDA device is present")
        train_stage.run(SPEC, [dataset], tmp_path / "r3", device="cuda", progress=False)


def test_evaluate_writes_metrics_table_and_predictions(tmp_path, dataset, capsys):
    train_stage.run(SPEC, [dataset], tmp_path / "run", progress=False)
    res = evaluate.run(tmp_path / "run", [dataset], tmp_path / "eval", split="val", progress=False)
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert set(metrics["maoe_deg"]) == {"all", "mean", "turn", "crossing", "detour", "proximity", "crowd", "other"}
    assert metrics["maoe_deg"]["crossing"] is None and len(metrics["aoe_deg_per_step"]) == 5
    assert set(metrics["baselines"]) == {"constant_velocity", "straight_to_goal"}
    table = pq.read_table(tmp_path / "eval" / "predictions.parquet")
    assert table.column_names == ["key", "pred_xy_m", "true_xy_m", "arrived_pred", "categories"]
    assert table.num_rows == res.counts["total"] > 0
    assert "| model |" in (tmp_path / "eval" / "table.md").read_text()
    evaluate.run(tmp_path / "run", [dataset], tmp_path / "eval2", split="val", progress=False)
    assert pq.read_table(tmp_path / "eval2" / "predictions.parquet").equals(table)  # the same predictions
    assert evaluate.run(tmp_path / "run", [dataset], tmp_path / "eval", split="val", progress=False).skipped
    assert main(["evaluate", str(tmp_path / "run"), str(dataset), "--out", str(tmp_path / "e3"), "--split", "test", "-q"]) == 1
    assert "no test samples" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_killed_mid_training_resumes_to_the_same_weights(tmp_path, dataset):
    """kill -9 while training: the rerun of the same command goes on from the last checkpoint and ends
    with the weights of an uninterrupted run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    sets = ["--set", "image_height=48", "--set", "image_width=64", "--set", "batch_size=8", "--set", "checkpoint_every=2",
            "--set", "optim.warmup_steps=2", "--steps", "12", "-q", "--check-images", "skip"]
    exe = str(Path(sys.executable).parent / "socnav")
    subprocess.run([exe, "train", str(dataset), "--out", str(tmp_path / "clean"), *sets], check=True, capture_output=True)
    proc = subprocess.Popen([exe, "train", str(dataset), "--out", str(tmp_path / "killed"), *sets],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = tmp_path / "killed" / "last_checkpoint.json"
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if last.is_file() and json.loads(last.read_text())["step"] >= 4:
            os.kill(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.01)
    proc.wait()
    killed_at = json.loads(last.read_text())["step"]
    res = subprocess.run([exe, "train", str(dataset), "--out", str(tmp_path / "killed"), *sets], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    if killed_at < 12:
        assert f"resumed_from={killed_at}" in res.stdout
    a = (tmp_path / "clean" / "checkpoints" / "step_000012" / "model.safetensors").read_bytes()
    b = (tmp_path / "killed" / "checkpoints" / "step_000012" / "model.safetensors").read_bytes()
    assert a == b


def test_overwrite_never_deletes_what_a_user_put_in_a_run(tmp_path, dataset):
    from socnav_data.errors import UnsafeOutputError

    train_stage.run(SPEC, [dataset], tmp_path / "run", progress=False)
    (tmp_path / "run" / "notes.md").write_text("keep\n")
    with pytest.raises(UnsafeOutputError, match="notes.md, which no train run writes"):
        train_stage.run(dataclasses.replace(SPEC, seed=3), [dataset], tmp_path / "run", overwrite=True, progress=False)
    assert (tmp_path / "run" / "notes.md").is_file()
    (tmp_path / "run" / "notes.md").unlink()
    assert not train_stage.run(dataclasses.replace(SPEC, seed=3), [dataset], tmp_path / "run", overwrite=True,
                               progress=False).skipped
