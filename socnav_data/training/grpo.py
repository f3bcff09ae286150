"""SAFE-GRPO (paper section 4 and appendix): the flow policy's action expert refined by group-relative
policy optimisation on rewards computed against the scene's map.

    rollouts = sde_rollouts(policy, ctx, pad, spec, generator)    G stochastic chains per context
    step = GRPOStep(policy, reference, batch, spec, maps, generator)   rollouts, rewards, advantages
    step.loss()                                                    the clipped objective + KL, per update

- **Exploration** (after Flow-GRPO): the flow ODE dx = v dt becomes the SDE dx = v dt + sigma_tau dw,
  integrated with the policy's own Euler steps (K = `flow_steps`, dtau = 1/K). Each step is a Gaussian
  transition x_{k+1} ~ N(x_k + v_theta(x_k, tau_k | Z) dtau, sigma_k^2 dtau I) in the normalised waypoint
  space, so a chain's log-likelihood under any parameters is a sum of Gaussian log-densities.
  sigma_k = `sigma` (constant) or `sigma * (1 - tau_k)` ("decay": the last steps explore least).
- **Groups**: G rollouts per context (`group_size`); rewards (`rewards.total`: social on the map's
  distance transform, expert, smooth, efficiency) on the final waypoints in metres; advantages
  A_i = (R_i - mean_G) / (std_G + eps) within each group.
- **Objective**: the clipped policy gradient over every denoising step,
  -mean min(r A, clip(r, 1 - eps, 1 + eps) A) with r = p_theta(x_{k+1} | x_k) / p_old(x_{k+1} | x_k),
  plus `kl_beta` times the KL to the reference policy (the action expert the stage started from), which
  for two Gaussian steps of one variance is ||mu_theta - mu_ref||^2 / (2 sigma_k^2 dtau).
- **Only the action expert learns**: the context Z (vision, waypoints, fusion) is computed once, without
  gradients; the preset freezes every other part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt
from ..errors import SocnavError
from ..sim.maps import OccupancyMap
from .model import N_FUTURE, Policy
from .rewards import RewardSpec, to_map, total


class GRPOError(SocnavError):
    """SAFE-GRPO cannot run on this data (a sample without a map, a map not given)."""

    code = "grpo_failed"


@dataclass(frozen=True)
class GRPOSpec:
    """SAFE-GRPO settings (exploration, groups, clipping, KL) and the reward's weights."""

    group_size: PositiveInt = 8  # G rollouts per context
    sigma: PositiveFloat = 0.5  # SDE noise, normalised units per sqrt(flow time)
    sigma_schedule: Literal["constant", "decay"] = "decay"
    clip_eps: PositiveFloat = 0.2
    kl_beta: NonNegativeFloat = 0.01
    inner_steps: PositiveInt = 2  # policy updates on one batch of rollouts (the first is on-policy)
    adv_eps: PositiveFloat = 1e-4
    rewards: RewardSpec = field(default_factory=RewardSpec)


@dataclass
class Rollouts:
    """G chains per context: states [N, K + 1, 5, 2] (normalised; N = B * G, group-major per context)."""

    states: torch.Tensor
    logp: torch.Tensor  # [N, K] log-density of each transition under the sampling parameters
    stds: torch.Tensor  # [K] each transition's standard deviation


def step_stds(spec: GRPOSpec, steps: int, device: torch.device) -> torch.Tensor:
    """[K] standard deviation sigma_k sqrt(dtau) of each Euler-Maruyama step."""
    tau = torch.arange(steps, device=device, dtype=torch.float32) / steps
    sig = torch.full_like(tau, spec.sigma) if spec.sigma_schedule == "constant" else spec.sigma * (1.0 - tau)
    return sig * math.sqrt(1.0 / steps)


def _means(action: torch.nn.Module, states: torch.Tensor, ctx: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    """[N, K, 5, 2] transition means x_k + v(x_k, tau_k) / K of every step of the chains `states`."""
    n, k1 = states.shape[:2]
    k = k1 - 1
    x = states[:, :-1].reshape(n * k, N_FUTURE, 2)
    tau = (torch.arange(k, device=states.device, dtype=states.dtype) / k).repeat(n)
    v = action(x, tau, ctx.repeat_interleave(k, dim=0), pad.repeat_interleave(k, dim=0))
    return (x + v / k).reshape(n, k, N_FUTURE, 2)


def gaussian_logp(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, std^2 I) summed over the last two axes (5 waypoints x 2): [..., 5, 2] -> [...];
    `std` broadcasts against [...]."""
    var = (std**2)[..., None, None]
    return (-((x - mean) ** 2) / (2 * var) - 0.5 * torch.log(2 * math.pi * var)).sum(dim=(-1, -2))


@torch.no_grad()
def sde_rollouts(policy: Policy, ctx: torch.Tensor, pad: torch.Tensor, spec: GRPOSpec,
                 generator: torch.Generator | None = None) -> Rollouts:
    """G stochastic chains per context of `ctx` [B, L, d] (repeated group-major: rows b*G .. b*G + G - 1)."""
    g = spec.group_size
    ctx_g, pad_g = ctx.repeat_interleave(g, dim=0), pad.repeat_interleave(g, dim=0)
    n, k = ctx_g.shape[0], policy.spec.flow_steps
    stds = step_stds(spec, k, ctx.device)
    x = torch.randn((n, N_FUTURE, 2), generator=generator, device=ctx.device, dtype=torch.float32)
    states, logps = [x], []
    for i in range(k):
        tau = torch.full((n,), i / k, device=ctx.device, dtype=torch.float32)
        mean = x + policy.action(x, tau, ctx_g, pad_g) / k
        noise = torch.randn(mean.shape, generator=generator, device=ctx.device, dtype=torch.float32)
        x = mean + stds[i] * noise
        logps.append(gaussian_logp(x, mean, stds[i].expand(n)))
        states.append(x)
    return Rollouts(torch.stack(states, dim=1), torch.stack(logps, dim=1), stds)


def group_advantages(rewards: np.ndarray, group_size: int, eps: float = 1e-4) -> np.ndarray:
    """[B * G] rewards (group-major) -> advantages normalised within each group of G."""
    r = np.asarray(rewards, dtype=np.float64).reshape(-1, group_size)
    return ((r - r.mean(axis=1, keepdims=True)) / (r.std(axis=1, keepdims=True) + eps)).reshape(-1)


class MapIndex:
    """The maps SAFE-GRPO's social reward reads, by map id (their clearance: the distance transform)."""

    def __init__(self, maps: list[OccupancyMap]) -> None:
        self.maps = {m.map_id: m for m in maps}

    def map(self, map_id: str) -> OccupancyMap:
        """The map of `map_id`; `GRPOError` naming the maps given when it is not among them."""
        if map_id not in self.maps:
            raise GRPOError(None, "map_id", f"samples on map '{map_id}', which is not among the maps given "
                            f"({', '.join(sorted(self.maps)) or 'none'})", "pass the map with --maps PATH")
        return self.maps[map_id]

    def clearance(self, map_id: str):
        return self.map(map_id).clearance_at


def batch_rewards(pred_m: np.ndarray, batch: dict[str, Any], group_size: int, maps: MapIndex,
                  spec: RewardSpec) -> dict[str, np.ndarray]:
    """Rewards of [B * G, 5, 2] predicted waypoints (metres, robot frame) against each context's expert."""
    ids = batch.get("map_id") or [""] * len(batch["key"])
    if not all(ids):
        keys = [k for k, i in zip(batch["key"], ids, strict=True) if not i]
        raise GRPOError(None, "map_id", f"{len(keys)} sample(s) without a map ({', '.join(keys[:4])} ...): SAFE-GRPO "
                        "needs samples rendered from a map (family sim, socnav render)", "select them with `with_maps`")
    gt = batch["future_xy_m"].cpu().numpy().astype(np.float64)
    pose = batch["map_pose"].cpu().numpy().astype(np.float64)
    out: dict[str, list[np.ndarray]] = {}
    for b, map_id in enumerate(ids):
        rows = slice(b * group_size, (b + 1) * group_size)
        r = total(pred_m[rows], gt[b], pose[b], maps.clearance(map_id), spec)
        for name, v in r.items():
            out.setdefault(name, []).append(v)
    return {name: np.concatenate(v) for name, v in out.items()}


def with_maps(batch: dict[str, Any]) -> dict[str, Any]:
    """The rows of a batch that carry a map (a sim family also holds synthetic walks without one)."""
    ids = batch.get("map_id") or [""] * len(batch["key"])
    keep = [i for i, m in enumerate(ids) if m]
    if len(keep) == len(ids):
        return batch
    idx = torch.tensor(keep, dtype=torch.long)
    return {k: (v[idx.to(v.device)] if isinstance(v, torch.Tensor) else [v[i] for i in keep]) for k, v in batch.items()}


class GRPOStep:
    """One SAFE-GRPO step on a batch's samples with a map (`with_maps`; `contexts` says how many): rollouts
    and advantages once, then `inner_steps` clipped updates. A batch with none has nothing to learn from
    (`contexts` 0: the trainer skips the update)."""

    def __init__(self, policy: Policy, reference: torch.nn.Module, batch: dict[str, Any], spec: GRPOSpec,
                 maps: MapIndex, generator: torch.Generator | None = None) -> None:
        self.policy, self.reference, self.spec = policy, reference, spec
        batch = with_maps(batch)
        self.contexts = len(batch["key"])
        if not self.contexts:
            return
        with torch.no_grad():
            self.ctx, self.pad = policy.context(batch)
        roll = sde_rollouts(policy, self.ctx, self.pad, spec, generator)
        pred_m = policy.from_norm(roll.states[:, -1]).cpu().numpy().astype(np.float64)
        self.rewards = batch_rewards(pred_m, batch, spec.group_size, maps, spec.rewards)
        adv = group_advantages(self.rewards["total"], spec.group_size, spec.adv_eps)
        self.adv = torch.as_tensor(adv, dtype=torch.float32, device=self.ctx.device)
        self.roll = roll
        g = spec.group_size
        self.ctx_g, self.pad_g = self.ctx.repeat_interleave(g, dim=0), self.pad.repeat_interleave(g, dim=0)
        with torch.no_grad():
            self.ref_means = _means(reference, roll.states, self.ctx_g, self.pad_g)

    def loss(self) -> dict[str, torch.Tensor]:
        """The clipped objective + KL at the policy's current parameters (call once per inner step)."""
        roll, spec = self.roll, self.spec
        means = _means(self.policy.action, roll.states, self.ctx_g, self.pad_g)
        var = (roll.stds**2)[None, :, None, None]
        logp = gaussian_logp(roll.states[:, 1:], means, roll.stds[None, :].expand(means.shape[:2]))
        ratio = torch.exp(logp - roll.logp)
        a = self.adv[:, None]
        pg = -torch.minimum(ratio * a, ratio.clamp(1 - spec.clip_eps, 1 + spec.clip_eps) * a).mean()
        kl = (((means - self.ref_means) ** 2) / (2 * var)).sum(dim=(-1, -2)).mean()
        clipped = ((ratio - 1).abs() > spec.clip_eps).float().mean()
        return {"loss": pg + spec.kl_beta * kl, "main": pg, "kl": kl, "clip_frac": clipped}

    def figures(self) -> dict[str, float]:
        """Mean rewards of the rollouts (total and each term) and the contexts used, for the metrics."""
        if not self.contexts:
            return {"contexts": 0}
        return {**{f"reward_{k}": round(float(np.mean(v)), 6) for k, v in self.rewards.items()}, "contexts": self.contexts}


def social_metrics(pred_m: np.ndarray, true_m: np.ndarray, map_ids: list[str], poses: np.ndarray, maps: MapIndex,
                   spec: RewardSpec | None = None) -> dict[str, Any] | None:
    """SAFE-GRPO's view of predictions, on the samples that carry a map: mean rewards (each term and the
    total, the expert scoring itself as the reference), the mean clearance of predicted and expert
    waypoints (metres, from the map's distance transform) and the share of predicted waypoints on
    traversable cells (a per-waypoint Distance Compliance Rate). `pred_m`, `true_m`: [N, 5, 2] robot frame;
    `poses` [N, 3] map-frame anchors. None when no sample has a map."""
    spec = spec or RewardSpec()
    rows = [i for i, m in enumerate(map_ids) if m]
    if not rows:
        return None
    sums: dict[str, float] = {}
    clear_pred, clear_true, on = [], [], []
    for map_id in sorted({map_ids[i] for i in rows}):
        idx = np.array([i for i in rows if map_ids[i] == map_id])
        m = maps.map(map_id)
        r = total(pred_m[idx], true_m[idx], poses[idx], m.clearance_at, spec)
        ref = total(true_m[idx], true_m[idx], poses[idx], m.clearance_at, spec)
        for name, v in r.items():
            sums[name] = sums.get(name, 0.0) + float(v.sum())
        sums["expert_total"] = sums.get("expert_total", 0.0) + float(ref["total"].sum())
        pw, tw = to_map(pred_m[idx], poses[idx]).reshape(-1, 2), to_map(true_m[idx], poses[idx]).reshape(-1, 2)
        clear_pred.append(m.clearance_at(pw))
        clear_true.append(m.clearance_at(tw))
        on.append(m.traversable_at(pw))
    n = len(rows)
    out = {f"reward_{k}": v / n for k, v in sums.items() if k != "expert_total"}
    out.update({"reward_total_expert": sums["expert_total"] / n, "samples": n,
                "clearance_m": float(np.concatenate(clear_pred).mean()),
                "clearance_expert_m": float(np.concatenate(clear_true).mean()),
                "on_traversable": float(np.concatenate(on).mean())})
    return out
