"""SAFE-GRPO: SDE rollouts and their likelihoods, group advantages, the clipped objective, and learning."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from socnav_data.sim.maps import OccupancyMap
from socnav_data.training.grpo import (
    GRPOError,
    GRPOSpec,
    GRPOStep,
    MapIndex,
    batch_rewards,
    group_advantages,
    sde_rollouts,
    step_stds,
    with_maps,
)
from socnav_data.training.model import ModelSpec, Normaliser, Policy
from socnav_data.training.rewards import RewardSpec

B = 4


def _corridor() -> OccupancyMap:
    """A 3 m wide corridor along +x from the origin (0.1 m cells): clearance peaks on y = 0."""
    free = np.zeros((60, 300), bool)
    free[15:45, :] = True  # rows 15..44: y from 1.5 m down to -1.5 m (origin at the bottom-left: y0 = -3 m)
    return OccupancyMap("corridor", free, 0.1, origin_xy_m=(-5.0, -3.0))


def _batch(map_ids=("corridor",) * B) -> dict:
    g = torch.Generator().manual_seed(0)
    fut = torch.tensor([[[1.0 * (k + 1), 0.0] for k in range(5)]] * B)
    return {
        "key": [f"ep/{i:06d}" for i in range(B)],
        "obs": torch.randint(0, 255, (B, 6, 3, 32, 32), generator=g, dtype=torch.uint8),
        "history_xy_m": torch.tensor([[[-1.0 * (5 - k), 0.0] for k in range(6)]] * B),
        "history_mask": torch.ones(B, 6, dtype=torch.bool),
        "goal_xy_m": torch.tensor([[8.0, 0.0]] * B),
        "future_xy_m": fut,
        "future_mask": torch.ones(B, 5, dtype=torch.bool),
        "goal_arrived": torch.zeros(B, dtype=torch.bool),
        "map_id": list(map_ids),
        "map_pose": torch.tensor([[0.0, 0.0, 0.0]] * B, dtype=torch.float64),
    }


def _policy(seed: int = 0) -> Policy:
    torch.manual_seed(seed)
    return Policy(ModelSpec(), Normaliser(xy_mean=(3.0, 0.0), xy_std=(1.5, 1.0), goal_mean=(8.0, 0.0), goal_std=(2.0, 1.0)))


def test_step_noise_follows_its_schedule():
    spec = GRPOSpec(sigma=0.5, sigma_schedule="decay")
    s = step_stds(spec, 5, torch.device("cpu"))
    assert torch.allclose(s, torch.tensor([0.5, 0.4, 0.3, 0.2, 0.1]) * math.sqrt(0.2))
    c = step_stds(GRPOSpec(sigma=0.5, sigma_schedule="constant"), 5, torch.device("cpu"))
    assert torch.allclose(c, torch.full((5,), 0.5 * math.sqrt(0.2)))


def test_rollouts_are_group_major_seeded_and_their_likelihood_is_the_gaussian_density():
    policy = _policy()
    batch = _batch()
    with torch.no_grad():
        ctx, pad = policy.context(batch)
    spec = GRPOSpec(group_size=3)
    a = sde_rollouts(policy, ctx, pad, spec, torch.Generator().manual_seed(5))
    b = sde_rollouts(policy, ctx, pad, spec, torch.Generator().manual_seed(5))
    assert a.states.shape == (B * 3, 6, 5, 2) and a.logp.shape == (B * 3, 5)
    assert torch.equal(a.states, b.states)
    assert not torch.allclose(a.states[0, -1], a.states[1, -1])  # members of a group explore differently
    # Recompute step 2's log-density by hand from the drift of the flow at the chain's own state.
    k = policy.spec.flow_steps
    x = a.states[:, 2]
    with torch.no_grad():
        v = policy.action(x, torch.full((B * 3,), 2 / k), ctx.repeat_interleave(3, 0), pad.repeat_interleave(3, 0))
    mean = (x + v / k).numpy()
    std = float(a.stds[2])
    nxt = a.states[:, 3].numpy()
    by_hand = (-((nxt - mean) ** 2) / (2 * std**2) - 0.5 * math.log(2 * math.pi * std**2)).sum(axis=(1, 2))
    assert np.allclose(a.logp[:, 2].numpy(), by_hand, atol=1e-4)


def test_group_advantages_are_normalised_within_each_group():
    adv = group_advantages(np.array([1.0, 2.0, 3.0, 10.0, 10.0, 10.0]), 3, eps=0.0 + 1e-12)
    assert np.allclose(adv[:3], [-math.sqrt(1.5), 0.0, math.sqrt(1.5)])
    assert np.allclose(adv[3:], 0.0)  # a group whose rewards tie carries no signal


def test_samples_without_a_map_are_left_out_and_a_missing_map_is_an_error():
    batch = _batch(("corridor", "", "corridor", ""))
    kept = with_maps(batch)
    assert kept["key"] == ["ep/000000", "ep/000002"] and kept["obs"].shape[0] == 2
    pred = np.zeros((B * 2, 5, 2))
    with pytest.raises(GRPOError, match="without a map"):
        batch_rewards(pred, batch, 2, MapIndex([_corridor()]), RewardSpec())
    with pytest.raises(GRPOError, match="not among the maps given"):
        batch_rewards(pred, _batch(("elsewhere",) * B), 2, MapIndex([_corridor()]), RewardSpec())


def test_the_first_update_is_on_policy_and_the_kl_starts_at_zero():
    policy = _policy()
    reference = copy.deepcopy(policy.action)
    gen = torch.Generator().manual_seed(1)
    step = GRPOStep(policy, reference, _batch(), GRPOSpec(group_size=4), MapIndex([_corridor()]), gen)
    out = step.loss()
    assert float(out["kl"].detach()) == pytest.approx(0.0, abs=1e-10)  # the policy is its reference
    assert float(out["clip_frac"]) == 0.0
    # ratio = 1: the objective is -mean(A) = 0 up to the advantages' normalisation, but its gradient is not.
    assert abs(float(out["main"])) < 1e-5
    out["loss"].backward()
    grads = [p.grad for p in policy.action.parameters() if p.grad is not None]
    assert grads and sum(float(g.abs().sum()) for g in grads) > 0
    assert all(p.grad is None for p in policy.vision.parameters())  # the context is computed without gradients


def _mean_reward(policy: Policy, batch: dict, maps: MapIndex, spec: GRPOSpec) -> float:
    with torch.no_grad():
        ctx, pad = policy.context(batch)
    roll = sde_rollouts(policy, ctx, pad, spec, torch.Generator().manual_seed(123))
    pred = policy.from_norm(roll.states[:, -1]).numpy().astype(np.float64)
    return float(batch_rewards(pred, batch, spec.group_size, maps, spec.rewards)["total"].mean())


def test_safe_grpo_raises_the_reward_of_its_rollouts():
    policy = _policy(3)
    for name in ("vision", "waypoints", "fusion", "arrived"):
        policy.freeze((name,))
    reference = copy.deepcopy(policy.action)
    maps = MapIndex([_corridor()])
    spec = GRPOSpec(group_size=8, kl_beta=0.0, inner_steps=2)
    batch = _batch()
    eval_spec = GRPOSpec(group_size=32)
    before = _mean_reward(policy, batch, maps, eval_spec)
    opt = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=3e-3)
    for it in range(30):
        step = GRPOStep(policy, reference, batch, spec, maps, torch.Generator().manual_seed(1000 + it))
        for _ in range(spec.inner_steps):
            out = step.loss()
            opt.zero_grad()
            out["loss"].backward()
            opt.step()
    after = _mean_reward(policy, batch, maps, eval_spec)
    print(f"SAFE-GRPO: mean rollout reward {before:.3f} -> {after:.3f}")
    assert after > before + 0.2, (before, after)


# -- the safe_grpo preset through the train stage, on rendered sim samples -------------------------------
@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    from dataclasses import replace

    from pipelines import build_samples, plan_trajectories, render_views
    from pipelines import train as train_stage
    from socnav_data.sim.render import CameraSpec
    from socnav_data.sim.synthetic import CitySpec, write_city
    from socnav_data.sim.views import WalkTiming
    from socnav_data.splits import SplitSpec

    root = tmp_path_factory.mktemp("grpo")
    yml, net = write_city(root / "maps", "city", CitySpec(blocks_x=2, blocks_y=2, block_m=24.0, street_m=10.0, seed=3))
    plan_trajectories.run(replace(plan_trajectories.PRESETS["small"], trajectories=2, recoveries=1), yml, net, root / "plan")
    cfg = replace(render_views.PRESETS["default"], camera=CameraSpec(width=64, height=48), split_unit="trajectory",
                  timing=WalkTiming(frame_rate_hz=1.0, pose_rate_hz=10.0))
    render_views.run(cfg, root / "plan", yml, root / "episodes", progress=False)
    build_samples.run(replace(build_samples.PRESETS["small"], splits=SplitSpec(1.0, 0.0, 0.0)), [root / "episodes"],
                      root / "samples", progress=False)
    tiny = replace(train_stage.PRESETS["tiny"], steps=2, batch_size=4, image_height=48, image_width=64, checkpoint_every=2)
    train_stage.run(tiny, [root / "samples"], root / "il", progress=False)
    return yml, root


def _grpo_cfg(steps: int):
    from dataclasses import replace

    from pipelines import train as train_stage

    base = train_stage.PRESETS["safe_grpo"]
    return replace(base, steps=steps, batch_size=2, image_height=48, image_width=64, checkpoint_every=2,
                   grpo=replace(base.grpo, group_size=4))


def test_the_safe_grpo_preset_trains_only_the_action_expert_and_resumes_exactly(sim_data, tmp_path):
    from safetensors.torch import load_file

    from pipelines import train as train_stage

    yml, root = sim_data
    data = [root / "samples"]
    full = train_stage.run(_grpo_cfg(4), data, tmp_path / "full", init=root / "il", maps=[yml], progress=False)
    assert full.counts["steps"] == 4 and (tmp_path / "full" / "reference.safetensors").is_file()
    rows = [__import__("json").loads(x) for x in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    assert all("reward_total" in r and r["contexts"] == 2 for r in rows)
    w_init = load_file(str(root / "il" / "checkpoints" / "step_000002" / "model.safetensors"))
    w_full = load_file(str(tmp_path / "full" / "checkpoints" / "step_000004" / "model.safetensors"))
    changed = {k.split(".")[0] for k in w_init if not torch.equal(w_init[k], w_full[k])}
    assert changed == {"action"}  # vision, waypoints, fusion and the arrived head stay as initialised
    train_stage.run(_grpo_cfg(4), data, tmp_path / "split", init=root / "il", maps=[yml], stop_after=2, progress=False)
    train_stage.run(_grpo_cfg(4), data, tmp_path / "split", init=root / "il", maps=[yml], progress=False)
    w_split = load_file(str(tmp_path / "split" / "checkpoints" / "step_000004" / "model.safetensors"))
    assert all(torch.equal(w_full[k], w_split[k]) for k in w_full)


def test_safe_grpo_refuses_to_start_without_what_it_needs(sim_data, tmp_path):
    from pipelines import train as train_stage
    from socnav_data.sim.synthetic import write_city
    from socnav_data.training.train import TrainingError

    yml, root = sim_data
    data = [root / "samples"]
    with pytest.raises(TrainingError, match="--init"):
        train_stage.run(_grpo_cfg(2), data, tmp_path / "a", maps=[yml], progress=False)
    with pytest.raises(TrainingError, match="pass them"):
        train_stage.run(_grpo_cfg(2), data, tmp_path / "b", init=root / "il", progress=False)
    other, _ = write_city(tmp_path / "other", "elsewhere")
    with pytest.raises(TrainingError, match="no map given for map id"):
        train_stage.run(_grpo_cfg(2), data, tmp_path / "c", init=root / "il", maps=[other], progress=False)


def test_evaluate_with_maps_reports_the_social_view_of_the_predictions(sim_data, tmp_path):
    import json

    from pipelines import evaluate

    yml, root = sim_data
    res = evaluate.run(root / "il", [root / "samples"], tmp_path / "eval", split="train", maps=[yml], progress=False)
    social = json.loads((tmp_path / "eval" / "metrics.json").read_text())["social"]
    assert social["samples"] == res.counts["total"]  # every sample of this dataset was rendered from the map
    assert 0.0 <= social["on_traversable"] <= 1.0 and social["clearance_m"] >= 0.0
    # The expert scored against itself: social 1 (equal clearance), expert 1, efficiency 1, smooth <= 1.
    assert 2.5 <= social["reward_total_expert"] <= 3.0
    assert "social (" in res.summary and "on traversable=" in res.summary
