"""The waypoint policy: the paper's architecture (appendix "Model Architecture") at toy scale.

    obs [B, 6, 3, H, W] uint8 ──VisionEncoder (CNN, shared over frames)──► 6 frame tokens ┐
    P_{t-5..t} [B, 6, 2] m, g [B, 2] m ──WaypointEncoder──────────────► 6 + 1 tokens      ├─► Fusion
                                                                                           ┘ (transformer)
    context Z ──ActionExpert: conditional flow matching (rectified flow) ──► A_{t+1..t+5} [B, 5, 2] m
              └─arrived head (a logit: the goal lies within the horizon)

Positions enter and leave in metres (robot frame at t: x forward, y left); inside they are normalised
with dataset statistics (`Normaliser`, computed from the shards by the trainer and saved with the
checkpoint). Masked history slots are left out of attention. The action expert predicts the velocity
field v(x_tau, tau | Z) of the straight path from noise x_0 to the normalised waypoints x_1; sampling
integrates it with `flow_steps` Euler steps (5, as the paper's table). The `regression` kind replaces
the flow by a direct prediction from Z: the plain baseline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from ..config import PositiveInt

MODULES = ("vision", "waypoints", "fusion", "action", "arrived")  # names `freeze` can take
N_OBS, N_FUTURE = 6, 5


@dataclass(frozen=True)
class ModelSpec:
    """Sizes of the policy (the presets of pipelines/train.py: tiny < 1 M parameters, small ~10 M)."""

    kind: Literal["flow", "regression"] = "flow"
    d_model: PositiveInt = 64
    heads: PositiveInt = 4
    fusion_layers: PositiveInt = 2
    action_layers: PositiveInt = 2
    cnn_channels: tuple[PositiveInt, ...] = (16, 32, 64, 64)  # one stride-2 stage each
    flow_steps: PositiveInt = 5  # Euler steps from noise to waypoints at inference (the paper's 5)

    def __post_init__(self) -> None:
        from ..config import raise_problems

        raise_problems([("model.d_model/heads", f"d_model {self.d_model} is not a multiple of heads {self.heads}")]
                       if self.d_model % self.heads else [])


@dataclass(frozen=True)
class Normaliser:
    """Per-component mean and std (metres) of waypoints and goals, from the training shards."""

    xy_mean: tuple[float, float] = (0.0, 0.0)
    xy_std: tuple[float, float] = (1.0, 1.0)
    goal_mean: tuple[float, float] = (0.0, 0.0)
    goal_std: tuple[float, float] = (1.0, 1.0)
    image_mean: tuple[float, float, float] = (0.5, 0.5, 0.5)  # of pixel values / 255
    image_std: tuple[float, float, float] = (0.25, 0.25, 0.25)
    extra: dict[str, float] = field(default_factory=dict)  # counts the statistics came from (for the record)


class _Buffers(nn.Module):
    """The normaliser as tensors that follow the model's device."""

    def __init__(self, norm: Normaliser) -> None:
        super().__init__()
        for name in ("xy_mean", "xy_std", "goal_mean", "goal_std", "image_mean", "image_std"):
            self.register_buffer(name, torch.tensor(getattr(norm, name), dtype=torch.float32), persistent=False)


class VisionEncoder(nn.Module):
    """A small CNN, shared over the observations: [B, K, 3, H, W] uint8 -> [B, K, d] tokens."""

    def __init__(self, channels: tuple[int, ...], d_model: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(channels):
            layers += [nn.Conv2d(c_in, c, 5 if i == 0 else 3, stride=2, padding=2 if i == 0 else 1, bias=False),
                       nn.GroupNorm(min(8, c), c), nn.GELU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.proj = nn.Linear(c_in, d_model)

    def forward(self, obs: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        b, k = obs.shape[:2]
        x = obs.flatten(0, 1).float().div_(255.0)
        x = (x - mean.view(1, 3, 1, 1)) / std.view(1, 3, 1, 1)
        feats = self.net(x).mean(dim=(2, 3))  # global average pool: [B*K, C]
        return self.proj(feats).view(b, k, -1)


class WaypointEncoder(nn.Module):
    """History positions and the goal -> 6 + 1 tokens (normalised inputs)."""

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.pos = nn.Sequential(nn.Linear(2, d_model), nn.GELU(), nn.Linear(d_model, d_model))
        # The goal: its normalised position, its direction and log distance (far goals stay in range).
        self.goal = nn.Sequential(nn.Linear(5, d_model), nn.GELU(), nn.Linear(d_model, d_model))

    def forward(self, hist_n: torch.Tensor, goal_n: torch.Tensor, goal_m: torch.Tensor) -> torch.Tensor:
        dist = goal_m.norm(dim=-1, keepdim=True)
        direction = goal_m / dist.clamp_min(1e-6)
        goal_feat = torch.cat([goal_n, direction, torch.log1p(dist)], dim=-1)
        return torch.cat([self.pos(hist_n), self.goal(goal_feat).unsqueeze(1)], dim=1)


def _encoder(d: int, heads: int, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(d, heads, 4 * d, dropout=0.0, activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of flow times tau in [0, 1]: [B] -> [B, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    args = tau.float()[:, None] * 1000.0 * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


class ActionExpert(nn.Module):
    """v(x_tau, tau | Z): 5 action tokens attend to themselves and to the context tokens."""

    def __init__(self, d: int, heads: int, layers: int) -> None:
        super().__init__()
        self.inp = nn.Linear(2, d)
        self.slot = nn.Parameter(torch.zeros(1, N_FUTURE, d))
        self.time = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, d))
        layer = nn.TransformerDecoderLayer(d, heads, 4 * d, dropout=0.0, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.net = nn.TransformerDecoder(layer, layers)
        self.out = nn.Linear(d, 2)
        self.d = d

    def forward(self, x: torch.Tensor, tau: torch.Tensor, ctx: torch.Tensor, ctx_pad: torch.Tensor) -> torch.Tensor:
        h = self.inp(x) + self.slot + self.time(time_embedding(tau, self.d)).unsqueeze(1)
        return self.out(self.net(h, ctx, memory_key_padding_mask=ctx_pad))


class Policy(nn.Module):
    """The whole policy; `loss` for training, `predict` for waypoints in metres."""

    def __init__(self, spec: ModelSpec, norm: Normaliser) -> None:
        super().__init__()
        self.spec, self.norm = spec, norm
        d = spec.d_model
        self.stats = _Buffers(norm)
        self.vision = VisionEncoder(spec.cnn_channels, d)
        self.waypoints = WaypointEncoder(d)
        # Token kinds (frame, position, goal, summary) and history slots, learned.
        self.fusion_embed = nn.ParameterDict({
            "kind": nn.Parameter(torch.zeros(4, d)), "slot": nn.Parameter(torch.zeros(N_OBS, d)),
            "summary": nn.Parameter(torch.zeros(1, 1, d))})
        nn.init.normal_(self.fusion_embed["kind"], std=0.02)
        nn.init.normal_(self.fusion_embed["slot"], std=0.02)
        self.fusion = _encoder(d, spec.heads, spec.fusion_layers)
        self.arrived = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 1))
        if spec.kind == "flow":
            self.action: nn.Module = ActionExpert(d, spec.heads, spec.action_layers)
        else:
            self.action = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, N_FUTURE * 2))

    # -- normalisation ----------------------------------------------------------------------------
    def to_norm(self, xy_m: torch.Tensor) -> torch.Tensor:
        return (xy_m - self.stats.xy_mean) / self.stats.xy_std

    def from_norm(self, xy_n: torch.Tensor) -> torch.Tensor:
        return xy_n * self.stats.xy_std + self.stats.xy_mean

    # -- context ----------------------------------------------------------------------------------
    def context(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused tokens [B, 14, d] (summary token first) and their padding mask [B, 14] (True = left out)."""
        s, e = self.stats, self.fusion_embed
        frames = self.vision(batch["obs"], s.image_mean, s.image_std)  # [B, 6, d]
        hist_n = self.to_norm(batch["history_xy_m"]) * batch["history_mask"][..., None]
        goal_n = (batch["goal_xy_m"] - s.goal_mean) / s.goal_std
        wp = self.waypoints(hist_n, goal_n, batch["goal_xy_m"])  # [B, 7, d]
        b = frames.shape[0]
        tokens = torch.cat([
            e["summary"].expand(b, 1, -1) + e["kind"][3],
            frames + e["kind"][0] + e["slot"],
            wp[:, :N_OBS] + e["kind"][1] + e["slot"],
            wp[:, N_OBS:] + e["kind"][2],
        ], dim=1)
        hist_pad = ~batch["history_mask"]
        no = torch.zeros(b, 1, dtype=torch.bool, device=tokens.device)
        pad = torch.cat([no, hist_pad, hist_pad, no], dim=1)
        return self.fusion(tokens, src_key_padding_mask=pad), pad

    # -- training ---------------------------------------------------------------------------------
    def loss(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None,
             arrived_weight: float = 0.1) -> dict[str, torch.Tensor]:
        """Masked flow-matching (or regression) loss on the valid waypoints plus the arrived BCE."""
        ctx, pad = self.context(batch)
        target = self.to_norm(batch["future_xy_m"])  # x_1, [B, 5, 2]
        mask = batch["future_mask"][..., None].to(target.dtype).expand_as(target)
        if self.spec.kind == "flow":
            b = target.shape[0]
            noise = torch.randn(target.shape, generator=generator, device=target.device, dtype=target.dtype)
            tau = torch.rand((b,), generator=generator, device=target.device, dtype=target.dtype)
            x_tau = (1 - tau)[:, None, None] * noise + tau[:, None, None] * target
            pred = self.action(x_tau, tau, ctx, pad)
            err = (pred.float() - (target - noise)) ** 2
        else:
            pred = self.action(ctx[:, 0]).view(-1, N_FUTURE, 2)
            err = (pred.float() - target) ** 2
        main = (err * mask).sum() / mask.sum().clamp_min(1.0)
        arrived = F.binary_cross_entropy_with_logits(self.arrived(ctx[:, 0]).squeeze(-1).float(),
                                                     batch["goal_arrived"].float())
        return {"loss": main + arrived_weight * arrived, "main": main, "arrived": arrived}

    # -- inference --------------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None,
                steps: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(waypoints [B, 5, 2] metres, arrived probability [B]); the flow integrated with Euler steps."""
        ctx, pad = self.context(batch)
        b = ctx.shape[0]
        if self.spec.kind == "flow":
            k = steps or self.spec.flow_steps
            x = torch.randn((b, N_FUTURE, 2), generator=generator, device=ctx.device, dtype=ctx.dtype)
            for i in range(k):
                tau = torch.full((b,), i / k, device=ctx.device, dtype=ctx.dtype)
                x = x + self.action(x, tau, ctx, pad) / k
        else:
            x = self.action(ctx[:, 0]).view(-1, N_FUTURE, 2)
        return self.from_norm(x.float()), torch.sigmoid(self.arrived(ctx[:, 0]).squeeze(-1).float())

    def parameter_groups(self, weight_decay: float) -> list[dict]:
        """AdamW groups: weight decay on matrices and convolutions only (not norms, biases, embeddings)."""
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            (decay if p.ndim >= 2 and "fusion_embed" not in name and "slot" not in name else no_decay).append(p)
        return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]

    def freeze(self, names: tuple[str, ...]) -> None:
        """Stop training these parts (`MODULES`); the fusion includes its token embeddings."""
        for name in names:
            parts = [self.fusion, self.fusion_embed] if name == "fusion" else [getattr(self, name)]
            for part in parts:
                for p in part.parameters():
                    p.requires_grad_(False)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
