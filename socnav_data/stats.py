"""Dataset statistics of point-goal samples (`stats.json` beside `_manifest.json`), mergeable across shards.

    compute_stats(dataset_dir, *, seed=0, image_samples=256, files=None) -> dict
    merge_stats([stats_a, stats_b]) -> dict        write_stats(dataset_dir, stats) -> Path
    read_stats(dataset_dir) -> dict                normaliser(stats, feature, family=None) -> (mean, std)

Numeric features (`FEATURES`), all in the robot frame at t (x forward, y left, metres), over valid entries
only (masked slots of `history_mask` / `future_mask` never count):
    history_xy_m, future_xy_m, goal_xy_m   vectors [x, y] (history slot 5 is o_t, the origin, and counts)
    history_step_m     distance between consecutive valid history positions (t-5 .. t)
    future_step_m      distance between consecutive valid waypoints; the first from the origin (0, 0) at t
    future_yaw_change_rad  wrapped difference of consecutive valid future yaws; the first from 0 (yaw at t)
    speed_mps, yaw_rate_radps  future_step_m, future_yaw_change_rad over the time between the two poses
                       (future_stamp_ns, anchor_stamp_ns for the first); steps with dt <= 0 are left out
    goal_distance_m    |goal_xy_m|;  goal_path_m: the path distance to the goal
    goal_bearing_rad   atan2(y, x) of goal_xy_m (left out where |goal_xy_m| < 1e-9 m: undefined)
Non-finite values are left out and counted (`nonfinite` in the feature's state).

Method (also written as stats["method"]):
    moments: exact count, mean, M2 (sum of squared deviations from the mean), min and max per component,
        combined by Chan, Golub & LeVeque's parallel update; std = sqrt(M2 / count) (population std, numpy's
        ddof=0). Stats of parts merge into those of their union exactly up to float rounding (~1e-15
        relative; a mean near 0 relative to the feature's spread).
    quantiles: a DDSketch (Masson, Rim & Lee, VLDB 2019) per component, relative accuracy alpha = 0.005:
        a value v with |v| >= 1e-9 goes to bucket i = ceil(log_gamma |v|) of the store of its sign, gamma =
        (1 + alpha) / (1 - alpha), and stands for sign(v) * 2 gamma^i / (gamma + 1); |v| < 1e-9 goes to the
        zero bucket (stands for 0). Bucket counts add, so the sketch merged from parts is the sketch of their
        union, bucket for bucket, and gives the same quantiles. Quantile p is the rank quantile q =
        x_(floor(p (n - 1))) of the n sorted values (numpy's `np.quantile(..., method="lower")`); the
        estimate q̂ (clamped into the exact [min, max]; ranks 0 and n - 1 are min and max themselves)
        satisfies |q̂ - q| <= alpha |q| for |q| >= 1e-9 and |q̂ - q| < 1e-9 otherwise.
    images: per-channel (R, G, B) mean and std over the pixels of the o_t frame (history slot 5 only: the
        other slots are earlier rows' o_t again) of a seeded bottom-k subsample: per family, the
        `image_samples` rows with the smallest blake2b(f"{seed}:{key}") priority; "all" takes the
        `image_samples` smallest of those. A row's pick depends only on its key, so the subsample of a union
        is the bottom-k of its parts' subsamples, and sums of pixel values and of their squares (exact
        integers, 0..255) add: image stats merge exactly. Values are scaled to [0, 1]. `sizes` counts every
        row's image size ("WxH"), not only the subsample.

Layout (`STATS_KIND`):
    stats["features"][NAME] = {"unit", "components" (["x", "y"] or None), "all": S, "by_family": {FAMILY: S}}
    S = {"count", "mean", "std", "min", "max", "quantiles": {"0.01": ..., ..., "0.99": ...}}
        scalar features: numbers; vectors: `count` a number (the mask is per entry, both components share
        it), mean/std/min/max and each quantile a list [x, y]. A group without values: count 0, the rest null.
    stats["rows"] = {"all": N, "by_family": {...}}
    stats["tags"|"categories"] = {"all": T, "by_family": {FAMILY: T}}, T = {"rows", "counts": {NAME: n},
        "shares": {NAME: n / rows}}; a row counts once per tag or category (multi-label, so shares may sum
        above 1); categories are CityWalker's scenarios (`socnav_data.categories.categories_of`).
    stats["images"] = {"channels": ["r", "g", "b"], "slot": "o_t", "all": I, "by_family": {...}},
        I = {"frames", "pixels", "mean": [r, g, b], "std": [r, g, b], "sizes": {"WxH": rows}}
    stats["files"]: the shards covered ({path, sha256, samples}); stats["state"]: what a merge needs
        (per family: moments with M2, sparse sketches as "index:count" strings, counts, image samples).
Deterministic: the same shards give the same dict (and `write_stats` the same bytes). Streaming: one row
group of the needed columns at a time; the JPEG columns are read only for row groups holding a picked row.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .categories import CATEGORIES, categories_of
from .errors import ConfigError, ShardError, SocnavError
from .io.jpeg import decode_rgb
from .io.shards import iter_row_groups, open_shard, read_row_group, row_jpegs, table_columns
from .manifest import MANIFEST_NAME, read_manifest, samples_manifest, write_json_atomic

STATS_NAME = "stats.json"
STATS_KIND = "stats.point_goal.v1"
ALPHA = 0.005
ZERO_EPS = 1e-9  # |v| below this is the sketch's zero bucket (m, rad, ...)
QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
OT_SLOT = 5  # history slot of o_t
CHANNELS = ("r", "g", "b")
FLUSH_ROWS = 8192  # rows of feature values buffered before they are folded into the moments and sketches
HINT = "run `socnav stats {}`"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Feature:
    unit: str
    components: tuple[str, ...] | None  # None: a scalar


FEATURES: dict[str, Feature] = {
    "history_xy_m": Feature("m", ("x", "y")),
    "future_xy_m": Feature("m", ("x", "y")),
    "goal_xy_m": Feature("m", ("x", "y")),
    "history_step_m": Feature("m", None),
    "future_step_m": Feature("m", None),
    "goal_distance_m": Feature("m", None),
    "goal_path_m": Feature("m", None),
    "goal_bearing_rad": Feature("rad", None),
    "future_yaw_change_rad": Feature("rad", None),
    "speed_mps": Feature("m/s", None),
    "yaw_rate_radps": Feature("rad/s", None),
}
COLUMNS = ["key", "family", "anchor_stamp_ns", "history_mask", "history_xy_m", "history_stamp_ns", "future_mask",
           "future_xy_m", "future_yaw_rad", "future_stamp_ns", "goal_xy_m", "goal_path_m", "tags", "image_width",
           "image_height"]


def method_record(seed: int, image_samples: int) -> dict[str, Any]:
    """stats["method"]: how the numbers were made; parts merge only when theirs are equal."""
    return {
        "moments": "exact count/mean/M2/min/max per component, Chan et al. parallel merge; std = sqrt(M2/count)",
        "quantiles": {"sketch": "ddsketch", "alpha": ALPHA, "zero_threshold": ZERO_EPS,
                      "definition": "rank quantile x_(floor(p*(n-1))) (numpy method='lower')",
                      "bound": "|q_hat - q| <= alpha*|q| for |q| >= zero_threshold, < zero_threshold otherwise",
                      "merge": "exact (bucket counts add)"},
        "images": {"slot": "o_t", "seed": seed, "image_samples": image_samples, "scale": "[0, 1] (value / 255)",
                   "subsample": "per family the image_samples rows of smallest blake2b('{seed}:{key}'); all: the "
                                "image_samples smallest of those; sizes count every row",
                   "merge": "exact (integer sums of values and squares)"},
        "features": "robot frame at t over valid (unmasked) entries; see socnav_data/stats.py",
    }


# --- the quantile sketch -------------------------------------------------------------------------------

_GAMMA = (1 + ALPHA) / (1 - ALPHA)
_LOG_GAMMA = math.log(_GAMMA)


class Sketch:
    """DDSketch of one component: sparse positive and negative stores (bucket index -> count), a zero bucket."""

    __slots__ = ("zero", "pos", "neg")

    def __init__(self) -> None:
        self.zero = 0
        self.pos: Counter[int] = Counter()
        self.neg: Counter[int] = Counter()

    @property
    def count(self) -> int:
        return self.zero + sum(self.pos.values()) + sum(self.neg.values())

    def add(self, v: np.ndarray) -> None:
        """Add finite values [n]."""
        a = np.abs(v)
        self.zero += int(np.count_nonzero(a < ZERO_EPS))
        for store, sel in ((self.pos, v >= ZERO_EPS), (self.neg, v <= -ZERO_EPS)):
            if sel.any():
                idx, n = np.unique(np.ceil(np.log(a[sel]) / _LOG_GAMMA).astype(np.int64), return_counts=True)
                store.update(dict(zip(idx.tolist(), n.tolist(), strict=True)))

    def merge(self, other: Sketch) -> None:
        self.zero += other.zero
        self.pos.update(other.pos)
        self.neg.update(other.neg)

    def quantiles(self, ps: Sequence[float], lo: float, hi: float) -> list[float]:
        """Rank quantiles x_(floor(p (n-1))), each within alpha relative (see the module docstring)."""
        neg = sorted(self.neg, reverse=True)  # most negative first
        pos = sorted(self.pos)
        scale = 2.0 / (_GAMMA + 1.0)
        values = np.concatenate([-scale * _GAMMA ** np.array(neg, dtype=np.float64), np.zeros(1),
                                 scale * _GAMMA ** np.array(pos, dtype=np.float64)])
        counts = np.array([self.neg[i] for i in neg] + [self.zero] + [self.pos[i] for i in pos], dtype=np.int64)
        cum = np.cumsum(counts)
        n = int(cum[-1])
        out = []
        for p in ps:
            rank = math.floor(p * (n - 1))
            if rank <= 0 or rank >= n - 1:  # the extremes are known exactly
                out.append(float(lo if rank <= 0 else hi))
                continue
            j = int(np.searchsorted(cum, rank, side="right"))
            out.append(float(min(max(values[j], lo), hi)))
        return out

    def to_state(self) -> dict[str, Any]:
        return {"zero": self.zero, "pos": _encode(self.pos), "neg": _encode(self.neg)}

    @classmethod
    def from_state(cls, rec: dict[str, Any]) -> Sketch:
        s = cls()
        s.zero, s.pos, s.neg = int(rec["zero"]), _decode(rec["pos"]), _decode(rec["neg"])
        return s


def _encode(store: Counter[int]) -> str:
    """Sparse buckets as one compact string, "index:count" pairs by index."""
    return " ".join(f"{i}:{store[i]}" for i in sorted(store) if store[i])


def _decode(text: str) -> Counter[int]:
    out: Counter[int] = Counter()
    for pair in text.split():
        i, n = pair.split(":")
        out[int(i)] = int(n)
    return out


# --- moments and per-feature state -----------------------------------------------------------------------

class FeatureAcc:
    """Moments and sketches of one feature in one family; values [n, C] (C = 1 for scalars)."""

    def __init__(self, c: int) -> None:
        self.n = 0
        self.mean = np.zeros(c)
        self.m2 = np.zeros(c)
        self.min = np.full(c, np.inf)
        self.max = np.full(c, -np.inf)
        self.nonfinite = 0
        self.sketches = [Sketch() for _ in range(c)]

    def add(self, v: np.ndarray) -> None:
        ok = np.isfinite(v).all(axis=1)
        self.nonfinite += int(np.count_nonzero(~ok))
        v = v[ok]
        if not len(v):
            return
        mean = v.mean(axis=0)
        self._combine(len(v), mean, ((v - mean) ** 2).sum(axis=0), v.min(axis=0), v.max(axis=0))
        for j, s in enumerate(self.sketches):
            s.add(v[:, j])

    def _combine(self, nb: int, mb: np.ndarray, m2b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """Chan et al.: merge (nb, mean_b, M2_b) into (n, mean, M2)."""
        na = self.n
        if na == 0:
            self.n, self.mean, self.m2 = nb, mb.copy(), m2b.copy()
        else:
            n = na + nb
            d = mb - self.mean
            self.mean = self.mean + d * (nb / n)
            self.m2 = self.m2 + m2b + d * d * (na * nb / n)
            self.n = n
        self.min, self.max = np.minimum(self.min, lo), np.maximum(self.max, hi)

    def merge(self, other: FeatureAcc) -> None:
        self.nonfinite += other.nonfinite
        if other.n:
            self._combine(other.n, other.mean, other.m2, other.min, other.max)
        for s, o in zip(self.sketches, other.sketches, strict=True):
            s.merge(o)

    def summary(self, vector: bool) -> dict[str, Any]:
        if self.n == 0:
            return {"count": 0, "mean": None, "std": None, "min": None, "max": None, "quantiles": None}
        std = np.sqrt(self.m2 / self.n)
        qs = [s.quantiles(QUANTILES, float(lo), float(hi)) for s, lo, hi in zip(self.sketches, self.min, self.max, strict=True)]

        def val(a: Sequence[float]) -> Any:
            return [float(x) for x in a] if vector else float(a[0])

        return {"count": self.n, "mean": val(self.mean), "std": val(std), "min": val(self.min), "max": val(self.max),
                "quantiles": {f"{p:g}": val([q[k] for q in qs]) for k, p in enumerate(QUANTILES)}}

    def to_state(self) -> dict[str, Any]:
        some = self.n > 0
        return {"count": self.n, "mean": self.mean.tolist(), "m2": self.m2.tolist(),
                "min": self.min.tolist() if some else None, "max": self.max.tolist() if some else None,
                "nonfinite": self.nonfinite, "sketch": [s.to_state() for s in self.sketches]}

    @classmethod
    def from_state(cls, rec: dict[str, Any]) -> FeatureAcc:
        acc = cls(len(rec["sketch"]))
        acc.n, acc.nonfinite = int(rec["count"]), int(rec["nonfinite"])
        acc.mean, acc.m2 = np.array(rec["mean"], dtype=np.float64), np.array(rec["m2"], dtype=np.float64)
        if acc.n:
            acc.min, acc.max = np.array(rec["min"], dtype=np.float64), np.array(rec["max"], dtype=np.float64)
        acc.sketches = [Sketch.from_state(s) for s in rec["sketch"]]
        return acc


class FamilyAcc:
    """Everything the stats of one family are rendered from (and merged by)."""

    def __init__(self) -> None:
        self.rows = 0
        self.features = {name: FeatureAcc(len(f.components or (0,))) for name, f in FEATURES.items()}
        self.tags: Counter[str] = Counter()
        self.categories: Counter[str] = Counter()
        self.sizes: Counter[str] = Counter()
        self.images: list[dict[str, Any]] = []  # picked rows: prio, key, size, pixels, sum, sumsq (sorted)

    def merge(self, other: FamilyAcc, k: int) -> None:
        self.rows += other.rows
        for name, acc in self.features.items():
            acc.merge(other.features[name])
        self.tags.update(other.tags)
        self.categories.update(other.categories)
        self.sizes.update(other.sizes)
        self.images = _bottom_k(self.images + other.images, k)

    def to_state(self) -> dict[str, Any]:
        return {"rows": self.rows, "features": {n: a.to_state() for n, a in self.features.items()},
                "tags": dict(sorted(self.tags.items())), "categories": dict(sorted(self.categories.items())),
                "sizes": dict(sorted(self.sizes.items())), "images": self.images}

    @classmethod
    def from_state(cls, rec: dict[str, Any]) -> FamilyAcc:
        acc = cls()
        acc.rows = int(rec["rows"])
        missing = sorted(set(FEATURES) - set(rec["features"]))
        if missing:
            raise ValueError(f"state lacks feature(s) {', '.join(missing)}")
        acc.features = {n: FeatureAcc.from_state(rec["features"][n]) for n in FEATURES}
        acc.tags, acc.categories, acc.sizes = Counter(rec["tags"]), Counter(rec["categories"]), Counter(rec["sizes"])
        acc.images = list(rec["images"])
        return acc


def _bottom_k(items: list[dict[str, Any]], k: int) -> list[dict[str, Any]]:
    return sorted(items, key=lambda d: (d["prio"], d["key"]))[:k]


def _priority(seed: int, key: str) -> str:
    return hashlib.blake2b(f"{seed}:{key}".encode(), digest_size=8).hexdigest()


# --- per row group ------------------------------------------------------------------------------------

def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _chain(pts: np.ndarray, mask: np.ndarray, stamps: np.ndarray, yaw: np.ndarray | None):
    """Steps between consecutive valid slots of [N, K] sequences (slot k against the last valid slot < k).

    Returns (step_m, dt_s, dyaw_rad or None, row) for every valid slot with a valid predecessor."""
    n, k = mask.shape
    last = np.maximum.accumulate(np.where(mask, np.arange(k), -1), axis=1)
    prev = last[:, :-1]
    ok = mask[:, 1:] & (prev >= 0)
    p = np.maximum(prev, 0)
    d = pts[:, 1:] - np.take_along_axis(pts, p[..., None], axis=1)
    step = np.hypot(d[..., 0], d[..., 1])[ok]
    dt = ((stamps[:, 1:] - np.take_along_axis(stamps, p, axis=1)) / 1e9)[ok]
    dyaw = _wrap(yaw[:, 1:] - np.take_along_axis(yaw, p, axis=1))[ok] if yaw is not None else None
    rows = np.broadcast_to(np.arange(n)[:, None], ok.shape)[ok]
    return step, dt, dyaw, rows


def features_of(c: dict[str, Any]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Feature values of one row group (`table_columns` of `COLUMNS`): NAME -> (values [n, C], row [n])."""
    n = len(c["key"])
    rows = np.arange(n)
    hm, fm = c["history_mask"].astype(bool), c["future_mask"].astype(bool)
    hxy, fxy = c["history_xy_m"].astype(np.float64), c["future_xy_m"].astype(np.float64)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def per_slot(mask: np.ndarray) -> np.ndarray:
        return np.broadcast_to(rows[:, None], mask.shape)[mask]

    out["history_xy_m"] = (hxy[hm], per_slot(hm))
    out["future_xy_m"] = (fxy[fm], per_slot(fm))
    step, _, _, r = _chain(hxy, hm, c["history_stamp_ns"].astype(np.int64), None)
    out["history_step_m"] = (step[:, None], r)
    # The future chain starts at the origin: pose at t is (0, 0), yaw 0, time anchor_stamp_ns.
    pts = np.concatenate([np.zeros((n, 1, 2)), fxy], axis=1)
    mask = np.concatenate([np.ones((n, 1), bool), fm], axis=1)
    stamps = np.concatenate([c["anchor_stamp_ns"].astype(np.int64)[:, None], c["future_stamp_ns"].astype(np.int64)], axis=1)
    yaw = np.concatenate([np.zeros((n, 1)), c["future_yaw_rad"].astype(np.float64)], axis=1)
    step, dt, dyaw, r = _chain(pts, mask, stamps, yaw)
    out["future_step_m"] = (step[:, None], r)
    out["future_yaw_change_rad"] = (dyaw[:, None], r)
    moving = dt > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        out["speed_mps"] = ((step / dt)[moving][:, None], r[moving])
        out["yaw_rate_radps"] = ((dyaw / dt)[moving][:, None], r[moving])
    goal = c["goal_xy_m"].astype(np.float64)
    dist = np.hypot(goal[:, 0], goal[:, 1])
    out["goal_xy_m"] = (goal, rows)
    out["goal_distance_m"] = (dist[:, None], rows)
    out["goal_path_m"] = (c["goal_path_m"].astype(np.float64)[:, None], rows)
    far = dist >= ZERO_EPS
    out["goal_bearing_rad"] = (np.arctan2(goal[far, 1], goal[far, 0])[:, None], rows[far])
    return out


class _Collector:
    """Streams row groups into per-family accumulators, buffering feature values up to `FLUSH_ROWS` rows."""

    def __init__(self, seed: int, k: int) -> None:
        self.seed, self.k = seed, k
        self.fams: dict[str, FamilyAcc] = {}
        self.buf: dict[str, dict[str, list[np.ndarray]]] = {}
        self.buffered = 0
        self.picks: dict[str, list[tuple[str, str, int, int, int]]] = {}  # family -> (prio, key, file, group, row)

    def add(self, c: dict[str, Any], file: int, group: int) -> None:
        fam = np.asarray(c["family"], dtype=object)
        feats = features_of(c)
        cats = categories_of(c["tags"], c["future_xy_m"], c["future_mask"].astype(bool), c["goal_xy_m"])
        ot = c["history_mask"][:, OT_SLOT].astype(bool)
        for f in sorted(set(c["family"])):
            acc = self.fams.setdefault(f, FamilyAcc())
            sel = fam == f
            acc.rows += int(sel.sum())
            buf = self.buf.setdefault(f, {name: [] for name in FEATURES})
            for name, (v, r) in feats.items():
                buf[name].append(v[sel[r]])
            picks = self.picks.setdefault(f, [])
            for i in np.flatnonzero(sel).tolist():
                acc.tags.update(set(c["tags"][i]))
                acc.categories.update(cats[i])
                acc.sizes[f"{int(c['image_width'][i])}x{int(c['image_height'][i])}"] += 1
                if self.k and ot[i]:
                    picks.append((_priority(self.seed, c["key"][i]), c["key"][i], file, group, i))
            if len(picks) > 4 * self.k:
                picks.sort()
                del picks[self.k:]
        self.buffered += len(fam)
        if self.buffered >= FLUSH_ROWS:
            self.flush()

    def flush(self) -> None:
        for f, buf in self.buf.items():
            for name, parts in buf.items():
                if parts:
                    self.fams[f].features[name].add(np.concatenate(parts))
                    parts.clear()
        self.buffered = 0

    def picked(self) -> dict[str, list[tuple[str, str, int, int, int]]]:
        return {f: sorted(p)[: self.k] for f, p in self.picks.items()}


_CHANNEL_OFFSET = np.array([0, 256, 512], dtype=np.intp)


def _jpeg_columns(names: Iterable[str]) -> list[str]:
    """The columns `row_jpegs` reads, in either layout (six `obs_jpeg_k`, or `frames` + `obs_frame`)."""
    return [n for n in names if n.startswith("obs_jpeg_") or n in ("frames", "obs_frame")]


def _measure_images(root: Path, entries: list[dict[str, Any]], jpeg_cols: list[list[str]], picked: dict[str, list],
                    fams: dict[str, FamilyAcc]) -> None:
    """Decode the picked rows' o_t frames (only the row groups holding them) into each family's image samples."""
    where: dict[tuple[int, int], list[tuple[str, str, str, int]]] = {}
    for f, picks in picked.items():
        for prio, key, file, group, row in picks:
            where.setdefault((file, group), []).append((f, prio, key, row))
    for (file, group), rows in sorted(where.items()):
        path = root / entries[file]["path"]
        cols = table_columns(read_row_group(path, group, columns=jpeg_cols[file]))
        for f, prio, key, row in rows:
            data = row_jpegs(cols, row)[OT_SLOT]
            if data is None:
                raise ShardError(path, "history_mask", f"row {key}: o_t is not masked but has no image")
            img = decode_rgb(data, where=f"{path} [{key}]")
            # One histogram pass over the three channels; sums from it are exact integers.
            hist = np.bincount((img.reshape(-1, 3) + _CHANNEL_OFFSET).ravel(), minlength=768).reshape(3, 256).astype(np.int64)
            v = np.arange(256, dtype=np.int64)
            fams[f].images.append({"prio": prio, "key": key, "size": f"{img.shape[1]}x{img.shape[0]}",
                                   "pixels": int(img.shape[0] * img.shape[1]),
                                   "sum": [int(h @ v) for h in hist], "sumsq": [int(h @ (v * v)) for h in hist]})
    for acc in fams.values():
        acc.images = _bottom_k(acc.images, len(acc.images))


# --- dataset level ------------------------------------------------------------------------------------

def _select(dataset_dir: Path, manifest: dict[str, Any], files: Sequence[str | Path] | None) -> list[dict[str, Any]]:
    listed = {f["path"]: f for f in manifest["files"]}
    if files is None:
        return [listed[p] for p in sorted(listed)]
    rels = []
    for p in files:
        p = Path(p)
        rels.append((p.relative_to(dataset_dir) if p.is_absolute() and p.is_relative_to(dataset_dir) else p).as_posix())
    unknown = sorted(set(rels) - set(listed))
    if unknown:
        raise ConfigError(dataset_dir / MANIFEST_NAME, "files", f"not listed in the manifest: {', '.join(unknown)}",
                          f"give shard paths relative to {dataset_dir}, e.g. {next(iter(sorted(listed)), '')}")
    return [listed[p] for p in sorted(set(rels))]


def _check_columns(dataset_dir: Path, entries: list[dict[str, Any]]) -> list[list[str]]:
    """Each shard's JPEG columns (for `row_jpegs`), after checking from the footers that every shard has the
    columns the stats read: one `ShardError` naming every shard and column missing."""
    jpeg_cols, problems = [], []
    for e in entries:
        names = open_shard(dataset_dir / e["path"]).schema_arrow.names
        jpeg_cols.append(_jpeg_columns(names))
        missing = [c for c in COLUMNS if c not in names] + ([] if jpeg_cols[-1] else ["obs_jpeg_0..5 or frames"])
        if missing:
            problems.append(f"{e['path']}: {', '.join(missing)}")
    if problems:
        raise ShardError(dataset_dir, None, f"column(s) missing, not point-goal shards: {'; '.join(problems)}")
    return jpeg_cols


def compute_stats(dataset_dir: Path, *, seed: int = 0, image_samples: int = 256,
                  files: Sequence[str | Path] | None = None, progress: bool = False) -> dict[str, Any]:
    """Stats of a point-goal samples folder (or of the listed shards of it, `files`: paths relative to it).

    Reads one row group of the needed columns at a time, then the JPEG columns of the row groups holding
    the picked rows. Raises `SocnavError` for a folder that is not a point-goal dataset, `ConfigError` for a
    file not in its manifest, `ShardError` for an unreadable shard or one missing columns.
    """
    dataset_dir = Path(dataset_dir)
    if seed < 0 or image_samples < 0:
        raise ConfigError(None, "seed/image_samples", f"must be non-negative integers, got {seed}, {image_samples}")
    entries = _select(dataset_dir, samples_manifest(dataset_dir), files)
    jpeg_cols = _check_columns(dataset_dir, entries)
    col = _Collector(seed, image_samples)
    with tqdm(total=sum(int(e["samples"]) for e in entries), desc="stats", unit="row", disable=not progress,
              leave=False) as bar:
        for i, e in enumerate(entries):
            path = dataset_dir / e["path"]
            for g, table in enumerate(iter_row_groups(path, COLUMNS)):
                col.add(table_columns(table), i, g)
                bar.update(table.num_rows)
    col.flush()
    _measure_images(dataset_dir, entries, jpeg_cols, col.picked(), col.fams)
    covered = [{"path": e["path"], "sha256": e["sha256"], "samples": int(e["samples"])} for e in entries]
    return _render(col.fams, covered, seed, image_samples)


def merge_stats(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The stats of the union of the parts' shards, from the parts alone (no shard is read).

    Moments merge exactly up to float rounding, sketches and image sums exactly. Raises `SocnavError` when
    the parts were computed with different methods (alpha, seed, image_samples) or share a shard.
    """
    if not parts:
        raise SocnavError(None, None, "nothing to merge: no stats given")
    for p in parts:
        if p.get("kind") != STATS_KIND:
            raise SocnavError(None, "kind", f"'{p.get('kind')}' is not {STATS_KIND}")
        if p["method"] != parts[0]["method"]:
            raise SocnavError(None, "method", "the parts were computed with different methods (alpha, seed or "
                              "image_samples): they do not merge", "recompute them with the same settings")
    covered = [f for p in parts for f in p["files"]]
    seen = Counter((f["path"], f["sha256"]) for f in covered)
    twice = sorted(path for (path, _), n in seen.items() if n > 1)
    if twice:
        raise SocnavError(None, "files", f"shard(s) in more than one part: {', '.join(twice)} (would count twice)")
    images = parts[0]["method"]["images"]
    k = int(images["image_samples"])
    fams: dict[str, FamilyAcc] = {}
    for p in parts:
        for f, rec in sorted(p["state"]["by_family"].items()):
            part = FamilyAcc.from_state(rec)
            if f in fams:
                fams[f].merge(part, k)
            else:
                fams[f] = part
    return _render(fams, sorted(covered, key=lambda d: (d["path"], d["sha256"])), int(images["seed"]), k)


def _shares(counts: Counter[str], rows: int, names: Iterable[str] = ()) -> dict[str, Any]:
    c = {n: int(counts.get(n, 0)) for n in sorted(set(counts) | set(names))}
    return {"rows": rows, "counts": c, "shares": {n: (v / rows if rows else 0.0) for n, v in c.items()}}


def _image_summary(acc: FamilyAcc, images: list[dict[str, Any]]) -> dict[str, Any]:
    px = sum(d["pixels"] for d in images)
    out: dict[str, Any] = {"frames": len(images), "pixels": px, "sizes": dict(sorted(acc.sizes.items()))}
    if not px:
        return {**out, "mean": None, "std": None}
    s = [sum(d["sum"][ch] for d in images) for ch in range(3)]
    ss = [sum(d["sumsq"][ch] for d in images) for ch in range(3)]
    # Exact integers up to the last division: the same picks give the same bits, merged or not.
    out["mean"] = [s[ch] / (255 * px) for ch in range(3)]
    out["std"] = [math.sqrt(max(ss[ch] * px - s[ch] ** 2, 0) / (px * px)) / 255 for ch in range(3)]
    return out


def _render(fams: dict[str, FamilyAcc], covered: list[dict[str, Any]], seed: int, k: int) -> dict[str, Any]:
    """The stats dict from per-family accumulators: readable summaries, and the state a merge needs."""
    names = sorted(fams)
    total = FamilyAcc()
    for f in names:
        total.merge(fams[f], k)  # merge never changes its argument

    def block(fn) -> dict[str, Any]:
        return {"all": fn(total), "by_family": {f: fn(fams[f]) for f in names}}

    features = {}
    for name, spec in FEATURES.items():
        vector = spec.components is not None
        features[name] = {"unit": spec.unit, "components": list(spec.components) if vector else None,
                          **block(lambda a, n=name, v=vector: a.features[n].summary(v))}
    return {
        "kind": STATS_KIND,
        "method": method_record(seed, k),
        "files": covered,
        "rows": {"all": total.rows, "by_family": {f: fams[f].rows for f in names}},
        "features": features,
        "tags": block(lambda a: _shares(a.tags, a.rows)),
        "categories": block(lambda a: _shares(a.categories, a.rows, CATEGORIES)),
        "images": {"channels": list(CHANNELS), "slot": "o_t", **block(lambda a: _image_summary(a, a.images))},
        "state": {"by_family": {f: fams[f].to_state() for f in names}},
    }


# --- files and the trainer's view ---------------------------------------------------------------------

def write_stats(dataset_dir: Path, stats: dict[str, Any]) -> Path:
    """Write `stats` atomically as `dataset_dir/stats.json` (sorted keys: same stats, same bytes)."""
    if stats.get("kind") != STATS_KIND:
        raise SocnavError(None, "kind", f"'{stats.get('kind')}' is not {STATS_KIND}: not writing it")
    path = Path(dataset_dir) / STATS_NAME
    write_json_atomic(path, stats)
    return path


def read_stats(dataset_dir: Path) -> dict[str, Any]:
    """Read `dataset_dir/stats.json`; `SocnavError` naming the file when missing, corrupt or of another kind."""
    dataset_dir = Path(dataset_dir)
    path = dataset_dir / STATS_NAME
    hint = HINT.format(dataset_dir)
    try:
        stats = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise SocnavError(path, None, "stats missing", hint) from exc
    except UnicodeDecodeError as exc:
        raise SocnavError(path, None, f"not UTF-8 text (byte {exc.start}): not a stats file", hint) from exc
    except json.JSONDecodeError as exc:
        raise SocnavError(path, None, f"invalid JSON (truncated or edited?): {exc}", hint) from exc
    except OSError as exc:
        raise SocnavError(path, None, f"cannot read: {exc}") from exc
    if not isinstance(stats, dict) or stats.get("kind") != STATS_KIND:
        kind = stats.get("kind") if isinstance(stats, dict) else type(stats).__name__
        raise SocnavError(path, "kind", f"'{kind}' is not {STATS_KIND}", hint)
    missing = [k for k in ("method", "files", "rows", "features", "tags", "categories", "images", "state") if k not in stats]
    if missing:
        raise SocnavError(path, ", ".join(missing), "missing (written by another version?)", hint)
    return stats


def current_stats(dataset_dir: Path, *, seed: int = 0, image_samples: int = 256) -> dict[str, Any] | None:
    """The folder's `stats.json` when it covers exactly the shards its manifest lists and was computed with
    these settings (a rerun can skip), else None (missing, unreadable, stale or other settings)."""
    dataset_dir = Path(dataset_dir)
    if not (dataset_dir / STATS_NAME).is_file():
        return None
    try:
        stats = read_stats(dataset_dir)
    except SocnavError as exc:
        log.warning("%s: unreadable, recomputing (%s)", exc.path, exc.reason)
        return None
    if stats["method"] != method_record(seed, image_samples) or stale_files(dataset_dir, stats):
        return None
    return stats


def stale_files(dataset_dir: Path, stats: dict[str, Any]) -> list[str]:
    """Shards where `stats` and the folder's manifest disagree (listed by one only, or another sha256)."""
    have = {(f["path"], f["sha256"]) for f in stats["files"]}
    want = {(f["path"], f["sha256"]) for f in read_manifest(Path(dataset_dir))["files"]}
    return sorted({p for p, _ in have ^ want})


IMAGE_FEATURE = "image_rgb"  # `normaliser`'s name for the per-channel image stats


def normaliser(stats: dict[str, Any], feature: str, family: str | None = None,
               min_std: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of a feature for normalising it: float64 arrays, shape [] for scalars, [2] for vectors,
    [3] for `image_rgb` (per channel, in [0, 1]). `family` None: all families. std is at least `min_std`
    (a constant feature would divide by 0). `ConfigError` for an unknown feature or family, or no values."""
    if feature == IMAGE_FEATURE:
        groups = stats["images"]
    elif feature in stats["features"]:
        groups = stats["features"][feature]
    else:
        raise ConfigError(None, "feature", f"'{feature}' has no stats",
                          f"one of {', '.join(sorted(stats['features']))}, {IMAGE_FEATURE}")
    if family is None:
        block = groups["all"]
    elif family in groups["by_family"]:
        block = groups["by_family"][family]
    else:
        raise ConfigError(None, "family", f"no '{family}' samples in these stats",
                          f"families: {', '.join(sorted(groups['by_family'])) or 'none'}")
    if block["mean"] is None:
        raise ConfigError(None, "feature", f"'{feature}' has no values{f' in family {family}' if family else ''}")
    return np.asarray(block["mean"], dtype=np.float64), np.maximum(np.asarray(block["std"], dtype=np.float64), min_std)
