"""The page a reviewer reads before training on a samples dataset: one self-contained HTML file.

Sections: counts by family/dataset/split, the CityWalker scenario categories beside the benchmark's
shares, distributions of goal distance, path length to the goal, speed and yaw rate per family, a
top-down view of sampled trajectories per family, a grid of sampled observations, the skipped inputs by
reason, the scale records of the Episodes, and the `stats.json` table when the stats stage wrote one.

How it reads: light columns only, one row group at a time, into fixed-size accumulators (fine-binned
histograms, counters, one scale entry per Episode) and a seeded uniform sample of at most
`max_rows_plotted` rows per family; then only the row groups of the few rows shown in the observation
grid, with their JPEGs (through `row_jpegs`, so any shard layout works). Memory: one row group plus
that bounded state.

What it writes: HTML with inline CSS, no script and no external URL (a Content-Security-Policy meta
tag forbids any); plots are hand-written SVG and thumbnails JPEG/PNG, all as `data:` URIs. The same
dataset and seed give the same bytes (no clock, no absolute path, seeded sampling, fixed number
formats).
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .categories import CATEGORIES, categories_of
from .errors import SocnavError
from .io.images import encode_jpeg, encode_png, resize_rgb
from .io.shards import iter_row_groups, open_shard, read_row_group, row_jpegs, table_columns
from .manifest import samples_manifest, write_text_atomic
from .plots import _tile, _top_down

# CityWalker's benchmark (the paper's Table 1): share of test samples per scenario category.
CITYWALKER_SHARES = {"turn": 0.08, "crossing": 0.12, "detour": 0.12, "proximity": 0.06, "crowd": 0.07, "other": 0.55}
FAMILY_COLOURS = {"video": "#d9731a", "real": "#2c7fb8", "sim": "#31a354"}
OTHER_COLOURS = ("#756bb1", "#e7298a", "#666666", "#a6761d")
LIGHT_COLUMNS = [
    "key", "family", "split", "episode_id", "dataset", "anchor_stamp_ns", "history_mask", "history_xy_m",
    "future_stamp_ns", "future_mask", "future_xy_m", "future_yaw_rad", "goal_xy_m", "goal_path_m",
    "scale_method", "scale_m_per_unit", "scale_confidence", "tags",
]
THUMB_H, THUMB_W = 96, 150  # observation thumbnails fit in this box, pixels
TOP_DOWN_PX = 120
HIST_BINS = 40


# ---------------------------------------------------------------------------------------- accumulators


@dataclass(frozen=True)
class Feature:
    """One distribution shown per family: fine bins of `step` over [lo, hi) (values outside are counted)."""

    name: str
    label: str
    unit: str
    lo: float
    hi: float
    step: float
    note: str


FEATURES = (
    Feature("goal_distance_m", "goal distance", "m", 0.0, 1000.0, 0.1,
            "straight-line distance |g| from the robot at t to the goal"),
    Feature("goal_path_m", "path length to the goal", "m", 0.0, 2000.0, 0.1,
            "goal_path_m: distance along the episode from o_t to the goal"),
    Feature("speed_mps", "speed", "m/s", 0.0, 20.0, 0.01,
            "one value per future step: |A_k - A_(k-1)| / (t_k - t_(k-1)), A_0 = the robot at t; present steps only"),
    Feature("yaw_rate_dps", "yaw rate", "deg/s", -360.0, 360.0, 0.5,
            "one value per future step: wrapped heading change / time, left turns positive; present steps only"),
)


class StreamHist:
    """A histogram of fixed fine bins filled in pieces, with exact count, mean, min and max."""

    def __init__(self, lo: float, hi: float, step: float) -> None:
        self.lo, self.step = lo, step
        self.n = int(round((hi - lo) / step))
        self.counts = np.zeros(self.n + 2, np.int64)  # [below lo, bins..., at or above hi]
        self.count, self.total = 0, 0.0
        self.min, self.max = math.inf, -math.inf

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, np.float64).ravel()
        v = v[np.isfinite(v)]
        if v.size == 0:
            return
        idx = np.clip(np.floor((v - self.lo) / self.step).astype(np.int64) + 1, 0, self.n + 1)
        self.counts += np.bincount(idx, minlength=self.n + 2)
        self.count += int(v.size)
        self.total += float(v.sum())
        self.min, self.max = min(self.min, float(v.min())), max(self.max, float(v.max()))

    def merge(self, other: StreamHist) -> None:
        self.counts += other.counts
        self.count += other.count
        self.total += other.total
        self.min, self.max = min(self.min, other.min), max(self.max, other.max)

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan

    def quantile(self, q: float) -> float:
        """Approximate quantile (to one fine bin; the bin's centre, clamped to [min, max])."""
        if not self.count:
            return math.nan
        i = int(np.searchsorted(np.cumsum(self.counts), q * self.count, side="left"))
        if i == 0:
            return self.min
        if i >= self.n + 1:
            return self.max
        return min(max(self.lo + (i - 0.5) * self.step, self.min), self.max)


@dataclass
class Scale:
    """The scale record of one Episode, as its samples carry it."""

    family: str
    dataset: str
    samples: int = 0
    methods: set[str] = field(default_factory=set)
    m_per_unit: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    confidence: list[float] = field(default_factory=lambda: [math.inf, -math.inf])


class BottomK:
    """A uniform sample of at most k items from a stream: the k with the smallest random keys."""

    def __init__(self, k: int) -> None:
        self.k = k
        self.keys = np.empty(0)
        self.items: list[Any] = []

    def offer(self, keys: np.ndarray, item: Callable[[int], Any]) -> None:
        if self.k <= 0 or keys.size == 0:
            return
        limit = self.keys.max() if len(self.items) >= self.k else math.inf
        cand = np.nonzero(keys < limit)[0]
        if cand.size == 0:
            return
        all_keys = np.concatenate([self.keys, keys[cand]])
        all_items = self.items + [item(int(i)) for i in cand]
        order = np.argsort(all_keys, kind="stable")[: self.k]
        self.keys, self.items = all_keys[order], [all_items[i] for i in order]

    def first(self, n: int) -> list[Any]:
        """The n items of smallest key: themselves a uniform sample."""
        return self.items[:n]


@dataclass
class FamilyState:
    samples: int = 0
    hists: dict[str, StreamHist] = field(default_factory=lambda: {f.name: StreamHist(f.lo, f.hi, f.step) for f in FEATURES})
    categories: Counter[str] = field(default_factory=Counter)
    sample: BottomK = field(default_factory=lambda: BottomK(0))


def step_values(anchor_ns: np.ndarray, fut_ns: np.ndarray, fut_xy: np.ndarray, fut_yaw: np.ndarray,
                fut_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and yaw rate (deg/s) of every present future step of N samples.

    Args: anchor_ns [N], fut_ns [N, M], fut_xy [N, M, 2] (robot frame at t, metres), fut_yaw [N, M] (rad,
    0 at t), fut_mask [N, M]. A step k goes from slot k-1 (the robot at t for k = 0) to slot k; it counts
    when both ends are present and time advances. Returns two flat arrays of the counted steps.
    """
    n = fut_xy.shape[0]
    prev_xy = np.concatenate([np.zeros((n, 1, 2)), fut_xy[:, :-1]], axis=1)
    prev_ns = np.concatenate([anchor_ns[:, None], fut_ns[:, :-1]], axis=1)
    prev_ok = np.concatenate([np.ones((n, 1), bool), fut_mask[:, :-1]], axis=1)
    prev_yaw = np.concatenate([np.zeros((n, 1)), fut_yaw[:, :-1]], axis=1)
    dt = (fut_ns - prev_ns).astype(np.float64) / 1e9
    ok = fut_mask & prev_ok & (dt > 0)
    dist = np.hypot(*np.moveaxis(fut_xy - prev_xy, -1, 0))
    dyaw = (fut_yaw - prev_yaw + np.pi) % (2 * np.pi) - np.pi
    return dist[ok] / dt[ok], np.degrees(dyaw[ok] / dt[ok])


@dataclass
class Collected:
    """Everything the page shows that comes from the shards."""

    families: dict[str, FamilyState]
    scales: dict[str, Scale]
    rows_read: int
    files: list[str]


def collect(dataset_dir: Path, files: list[str], *, seed: int, max_rows_plotted: int, progress: bool) -> Collected:
    """Stream the light columns of `files` (paths relative to `dataset_dir`) one row group at a time."""
    rng = np.random.default_rng(seed)
    families: dict[str, FamilyState] = {}
    scales: dict[str, Scale] = {}
    rows_read = 0
    for fi, rel in enumerate(tqdm(files, desc="report", unit="file", disable=None if progress else True, leave=False)):
        for gi, table in enumerate(iter_row_groups(dataset_dir / rel, LIGHT_COLUMNS)):
            cols = table_columns(table)
            n = table.num_rows
            rows_read += n
            keys = rng.random(n)
            fam_col = np.asarray(cols["family"], dtype=object)
            for fam in sorted(set(cols["family"])):
                st = families.setdefault(fam, FamilyState(sample=BottomK(max_rows_plotted)))
                rows = np.nonzero(fam_col == fam)[0]
                _add_rows(st, cols, rows, keys[rows], (fi, gi))
            _add_scales(scales, cols)
    return Collected(dict(sorted(families.items())), dict(sorted(scales.items())), rows_read, files)


def _add_rows(st: FamilyState, cols: dict[str, Any], rows: np.ndarray, keys: np.ndarray, where: tuple[int, int]) -> None:
    fut_xy, fut_mask, goal = cols["future_xy_m"][rows], cols["future_mask"][rows], cols["goal_xy_m"][rows]
    st.samples += len(rows)
    st.hists["goal_distance_m"].add(np.hypot(goal[:, 0], goal[:, 1]))
    st.hists["goal_path_m"].add(cols["goal_path_m"][rows])
    speed, yaw_rate = step_values(cols["anchor_stamp_ns"][rows], cols["future_stamp_ns"][rows], fut_xy,
                                  cols["future_yaw_rad"][rows], fut_mask)
    st.hists["speed_mps"].add(speed)
    st.hists["yaw_rate_dps"].add(yaw_rate)
    tags = [cols["tags"][int(r)] for r in rows]
    for cats in categories_of(tags, fut_xy, fut_mask, goal):
        st.categories.update(cats)

    def item(i: int) -> dict[str, Any]:
        r = int(rows[i])
        # Copies, not views: a kept row must not hold its whole row group's arrays in memory.
        return {"key": cols["key"][r], "split": cols["split"][r], "tags": list(cols["tags"][r]),
                **{k: cols[k][r].copy() for k in ("history_xy_m", "history_mask", "future_xy_m", "future_mask", "goal_xy_m")},
                "where": (*where, r)}

    st.sample.offer(keys, item)


def _add_scales(scales: dict[str, Scale], cols: dict[str, Any]) -> None:
    per_episode = Counter(cols["episode_id"])
    records = zip(cols["episode_id"], cols["family"], cols["dataset"], cols["scale_method"],
                  cols["scale_m_per_unit"].tolist(), cols["scale_confidence"].tolist(), strict=True)
    for ep, fam, ds, method, mpu, conf in sorted(set(records)):
        s = scales.setdefault(ep, Scale(fam, ds))
        s.methods.add(method)
        s.m_per_unit[:] = [min(s.m_per_unit[0], mpu), max(s.m_per_unit[1], mpu)]
        s.confidence[:] = [min(s.confidence[0], conf), max(s.confidence[1], conf)]
    for ep, k in per_episode.items():
        scales[ep].samples += k


def observation_rows(dataset_dir: Path, files: list[str], picks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The picked rows with their six JPEGs (`obs`: bytes or None) and image size, reading only their row groups."""
    by_group: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for p in picks:
        by_group.setdefault(p["where"][:2], []).append(p)
    out: dict[int, dict[str, Any]] = {}
    order = {id(p): i for i, p in enumerate(picks)}
    for (fi, gi), group in sorted(by_group.items()):
        path = dataset_dir / files[fi]
        names = open_shard(path).schema_arrow.names
        image_cols = [c for c in names if c.startswith("obs_") or c == "frames"] + ["image_width", "image_height"]
        cols = table_columns(read_row_group(path, gi, image_cols))
        for p in group:
            r = p["where"][2]
            out[order[id(p)]] = {**p, "obs": row_jpegs(cols, r), "image_width": int(cols["image_width"][r]),
                                 "image_height": int(cols["image_height"][r])}
    return [out[i] for i in range(len(picks))]


# ---------------------------------------------------------------------------------------- SVG plots


def _f(x: float) -> str:
    """A coordinate in SVG: two decimals, no negative zero (fixed spelling keeps the bytes stable)."""
    s = f"{x:.2f}"
    return "0.00" if s == "-0.00" else s


def _nice(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k at least x (x > 0)."""
    e = 10.0 ** math.floor(math.log10(x))
    return next(m * e for m in (1, 2, 5, 10) if m * e >= x * (1 - 1e-9))


def _num(x: float) -> str:
    return f"{x:.6g}"


def _y_axis(top: float) -> tuple[float, float]:
    """(tick spacing, axis top) for shares up to `top`: 3 to 5 ticks of a 1-2-5 spacing."""
    tick = _nice(max(top, 1e-6) / 4)
    return tick, max(tick, math.ceil(top / tick - 1e-9) * tick)


def _share_label(y: float, tick: float) -> str:
    digits = max(0, -math.floor(math.log10(100 * tick) + 1e-9))
    return f"{100 * y:.{digits}f} %"


def _svg(width: int, height: int, body: Iterable[str]) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
            f'font-family="DejaVu Sans, Arial, sans-serif" font-size="11">'
            f'<rect width="{width}" height="{height}" fill="#ffffff"/>' + "".join(body) + "</svg>")


def _text(x: float, y: float, s: str, anchor: str = "start") -> str:
    return f'<text x="{_f(x)}" y="{_f(y)}" text-anchor="{anchor}">{html.escape(s)}</text>'


def family_colour(name: str, order: Sequence[str]) -> str:
    if name in FAMILY_COLOURS:
        return FAMILY_COLOURS[name]
    others = [f for f in order if f not in FAMILY_COLOURS]
    return OTHER_COLOURS[others.index(name) % len(OTHER_COLOURS)] if name in others else OTHER_COLOURS[0]


def display_bins(hists: Sequence[StreamHist], bins: int = HIST_BINS) -> tuple[np.ndarray, list[np.ndarray], int]:
    """Regroup the fine bins of same-binned histograms for display: (edges [B+1], counts [B] per
    histogram, values outside the shown range). The range runs from the smallest value to the 99.9th
    percentile of all histograms together, in bins of a 1-2-5 width."""
    total = sum(h.counts for h in hists)
    h0 = hists[0]
    inner = total[1:-1]
    nz = np.nonzero(inner)[0]
    if nz.size == 0:
        return np.array([h0.lo, h0.lo + h0.step]), [np.zeros(1, np.int64) for _ in hists], int(total.sum())
    cum = np.cumsum(inner)
    i0, i1 = int(nz[0]), int(np.searchsorted(cum, 0.999 * cum[-1], side="left"))
    g = max(1, int(round(_nice((i1 - i0 + 1) / bins * h0.step) / h0.step)))
    width = g * h0.step
    start = math.floor((h0.lo + i0 * h0.step) / width + 1e-9) * width  # edges on multiples of the width
    i0 = max(0, int(round((start - h0.lo) / h0.step)))
    nb = max(1, -(-(i1 + 1 - i0) // g))
    stop = min(i0 + nb * g, h0.n)
    edges = h0.lo + h0.step * np.arange(i0, i0 + nb * g + 1, g)
    out = []
    for h in hists:
        c = np.zeros(nb * g, np.int64)
        c[: stop - i0] = h.counts[1 + i0 : 1 + stop]
        out.append(c.reshape(nb, g).sum(axis=1))
    outside = int(total.sum() - sum(int(c.sum()) for c in out))
    return edges, out, outside


def svg_histogram(edges: np.ndarray, series: Sequence[tuple[str, str, np.ndarray]], xlabel: str,
                  width: int = 440, height: int = 230) -> str:
    """Step outlines of each series' share of its values per bin; series: (label, colour, counts)."""
    left, right, top, bottom = 48, 12, 12, 36
    pw, ph = width - left - right, height - top - bottom
    shares = [c / c.sum() if c.sum() else c.astype(np.float64) for _, _, c in series]
    ytick, ymax = _y_axis(max(float(s.max()) for s in shares))
    x0, x1 = float(edges[0]), float(edges[-1])

    def px(x: float) -> float:
        return left + (x - x0) / (x1 - x0) * pw

    def py(y: float) -> float:
        return top + ph - y / ymax * ph

    body = [f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#bbbbbb"/>']
    step = _nice((x1 - x0) / 5)
    t = math.ceil(x0 / step) * step
    while t <= x1 + 1e-9:
        body.append(f'<line x1="{_f(px(t))}" y1="{top + ph}" x2="{_f(px(t))}" y2="{top + ph + 4}" stroke="#555555"/>')
        body.append(_text(px(t), top + ph + 15, _num(round(t, 6)), "middle"))
        t += step
    for k in range(int(round(ymax / ytick)) + 1):
        y = ytick * k
        body.append(f'<line x1="{left - 4}" y1="{_f(py(y))}" x2="{left + pw}" y2="{_f(py(y))}" stroke="#eeeeee"/>')
        body.append(_text(left - 6, py(y) + 4, _share_label(y, ytick), "end"))
    for (_, colour, _), s in zip(series, shares, strict=True):
        pts = [f"{_f(px(x0))},{_f(py(0))}"]
        for i, v in enumerate(s):
            pts += [f"{_f(px(edges[i]))},{_f(py(v))}", f"{_f(px(edges[i + 1]))},{_f(py(v))}"]
        pts.append(f"{_f(px(x1))},{_f(py(0))}")
        body.append(f'<polyline points="{" ".join(pts)}" fill="{colour}" fill-opacity="0.12" stroke="{colour}" '
                    'stroke-width="1.6"/>')
    for i, (label, colour, _) in enumerate(series):
        y = top + 14 + 15 * i
        body.append(f'<rect x="{left + pw - 118}" y="{y - 9}" width="10" height="10" fill="{colour}"/>')
        body.append(_text(left + pw - 104, y, label))
    body.append(_text(left + pw / 2, height - 6, xlabel, "middle"))
    return _svg(width, height, body)


def svg_category_bars(groups: Sequence[tuple[str, str, dict[str, float]]], width: int = 760, height: int = 260) -> str:
    """Grouped bars of the share of samples in each category; groups: (label, colour, {category: share})."""
    left, right, top, bottom = 48, 12, 28, 40
    pw, ph = width - left - right, height - top - bottom
    ytick, ymax = _y_axis(max([v for _, _, d in groups for v in d.values()] + [0.05]))
    slot = pw / len(CATEGORIES)
    bw = slot * 0.8 / len(groups)
    body = [f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#bbbbbb"/>']
    for k in range(int(round(ymax / ytick)) + 1):
        y = top + ph - ph * k * ytick / ymax
        body.append(f'<line x1="{left - 4}" y1="{_f(y)}" x2="{left + pw}" y2="{_f(y)}" stroke="#eeeeee"/>')
        body.append(_text(left - 6, y + 4, _share_label(k * ytick, ytick), "end"))
    for ci, cat in enumerate(CATEGORIES):
        for gi, (_, colour, shares) in enumerate(groups):
            v = shares.get(cat, 0.0)
            h = v / ymax * ph
            x = left + ci * slot + slot * 0.1 + gi * bw
            body.append(f'<rect x="{_f(x)}" y="{_f(top + ph - h)}" width="{_f(bw - 1)}" height="{_f(h)}" fill="{colour}"/>')
        body.append(_text(left + (ci + 0.5) * slot, top + ph + 16, cat, "middle"))
    x = left
    for label, colour, _ in groups:
        body.append(f'<rect x="{_f(x)}" y="8" width="10" height="10" fill="{colour}"/>')
        body.append(_text(x + 14, 17, label))
        x += 24 + 7 * len(label)
    body.append(_text(left + pw / 2, height - 6, "share of samples in each category (a sample may be in several)", "middle"))
    return _svg(width, height, body)


def svg_top_down(items: Sequence[dict[str, Any]], colour: str, size: int = 300) -> str:
    """Sampled trajectories in the robot frame at t (x forward = up, y left = left): history blue,
    future waypoints in the family colour, goals inside the view red; rings at a 1-2-5 spacing."""
    pts = [np.asarray(it[k])[np.asarray(it[m], bool)] for it in items
           for k, m in (("history_xy_m", "history_mask"), ("future_xy_m", "future_mask"))]
    flat = np.concatenate([p for p in pts if p.size] or [np.zeros((1, 2))])
    reach = max(float(np.quantile(np.abs(flat), 0.99)), 2.0)
    half = _nice(reach * 1.1)
    c = size / 2
    s = (size / 2 - 6) / half

    def xy(p: np.ndarray) -> str:
        return " ".join(f"{_f(c - y * s)},{_f(c - x * s)}" for x, y in p)

    ring = _nice(half / 4)
    body = [f'<circle cx="{_f(c)}" cy="{_f(c)}" r="{_f(r * ring * s)}" fill="none" stroke="#e4e4e4"/>'
            for r in range(1, int(half / ring) + 1)]
    body += [f'<line x1="{_f(c)}" y1="0" x2="{_f(c)}" y2="{size}" stroke="#eeeeee"/>',
             f'<line x1="0" y1="{_f(c)}" x2="{size}" y2="{_f(c)}" stroke="#eeeeee"/>']
    for it in items:
        hist = np.asarray(it["history_xy_m"])[np.asarray(it["history_mask"], bool)]
        fut = np.asarray(it["future_xy_m"])[np.asarray(it["future_mask"], bool)]
        if len(hist) > 1:
            body.append(f'<polyline points="{xy(hist)}" fill="none" stroke="#4a6fd8" stroke-opacity="0.35" stroke-width="1"/>')
        if len(fut):
            body.append(f'<polyline points="{xy(np.vstack([[0.0, 0.0], fut]))}" fill="none" stroke="{colour}" '
                        f'stroke-opacity="0.55" stroke-width="1.2"/>')
        g = np.asarray(it["goal_xy_m"], np.float64)
        if abs(g[0]) < half and abs(g[1]) < half:
            body.append(f'<circle cx="{_f(c - g[1] * s)}" cy="{_f(c - g[0] * s)}" r="1.6" fill="#d62728" fill-opacity="0.6"/>')
    body.append(f'<polygon points="{_f(c)},{_f(c - 9)} {_f(c - 4)},{_f(c + 3)} {_f(c + 4)},{_f(c + 3)}" fill="#000000"/>')
    body.append(_text(6, size - 6, f"rings every {_num(ring)} m; view ±{_num(half)} m"))
    return _svg(size, size, body)


# ---------------------------------------------------------------------------------------- HTML

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;margin:0;color:#1d1d1f;background:#fafafa}
main{max-width:1280px;margin:0 auto;padding:16px 28px 48px}
h1{font-size:1.5em;margin:.4em 0}h2{font-size:1.2em;margin-top:1.8em;border-bottom:1px solid #ddd;padding-bottom:.2em}
h3{font-size:1em;margin:1em 0 .4em}
nav{position:sticky;top:0;background:#fafafa;border-bottom:1px solid #ddd;padding:6px 0;font-size:.9em;z-index:1}
nav a{margin-right:14px;color:#2c5fa8;text-decoration:none}
table{border-collapse:collapse;margin:.4em 0 1em;font-size:.9em;background:#fff}
th,td{border:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f0f0f0}td.num,th.num{text-align:right;font-variant-numeric:tabular-nums}
.row{display:flex;flex-wrap:wrap;gap:18px;align-items:flex-start}
figure{margin:0 0 8px;background:#fff;border:1px solid #e3e3e3;padding:6px}
figcaption{font-size:.82em;color:#555;max-width:440px}
.note{color:#555;font-size:.88em;max-width:960px}
.warn{background:#fff3cd;border:1px solid #e0c36a;padding:6px 10px;margin:8px 0}
.obs td{padding:2px}.obs img{display:block}
.tags{font-size:.8em;color:#555}code,pre{font-size:.85em}
pre{background:#fff;border:1px solid #ddd;padding:8px;overflow-x:auto;max-height:420px}
.scroll{overflow-x:auto}#stats td{white-space:nowrap}
"""

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"


def esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def data_uri(mime: str, data: bytes | str) -> str:
    raw = data.encode() if isinstance(data, str) else data
    return f"data:{mime};base64,{base64.b64encode(raw).decode('ascii')}"


def img(mime: str, data: bytes | str, alt: str) -> str:
    return f'<img src="{data_uri(mime, data)}" alt="{esc(alt)}">'


def svg_img(svg: str, alt: str) -> str:
    return img("image/svg+xml", svg, alt)


def _int(n: int) -> str:
    return f"{n:,}"


def _pct(k: int | float, n: int | float) -> str:
    return f"{100.0 * k / n:.1f} %" if n else "–"


def table(table_id: str, head: Sequence[str] | None, rows: Iterable[Sequence[Any]], num: Iterable[int] | None = None) -> str:
    """An HTML table (no header row when `head` is None); cells are escaped; the columns in `num`
    (default: all but the first) are right-aligned numbers."""
    rows = [list(r) for r in rows]
    width = len(head) if head is not None else max((len(r) for r in rows), default=0)
    right = set(range(1, width)) if num is None else set(num)
    cls = [' class="num"' if i in right else "" for i in range(width)]
    out = [f'<table id="{esc(table_id)}">']
    if head is not None:
        out.append("<thead><tr>" + "".join(f"<th{c}>{esc(h)}</th>" for h, c in zip(head, cls, strict=True)) + "</tr></thead>")
    out.append("<tbody>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td{cls[i] if i < len(cls) else ''}>{esc(v)}</td>" for i, v in enumerate(r)) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _count_table(table_id: str, what: str, counts: dict[str, int], total: int) -> str:
    return table(table_id, [what, "samples", "share"], [(k, _int(v), _pct(v, total)) for k, v in sorted(counts.items())])


def section_overview(name: str, manifest: dict[str, Any], col: Collected) -> str:
    c = manifest["counts"]
    files = [f for f in manifest["files"] if f["path"].endswith(".parquet")]
    size = sum(int(f["bytes"]) for f in files)
    rows = [("kind", manifest.get("kind")), ("samples", _int(c["total"])), ("files", f"{len(files)} ({size / 1e6:.1f} MB)"),
            ("episodes", _int(int(manifest.get("stats", {}).get("episodes", len(col.scales))))),
            ("recordings", _int(len(manifest.get("splits", {})))), ("skipped inputs", _int(len(manifest["skipped"]))),
            ("config hash", manifest["config_hash"]), ("package version", manifest.get("package_version"))]
    warn = ""
    if col.rows_read != c["total"]:
        warn = (f'<p class="warn">The manifest counts {_int(c["total"])} samples but its shards hold '
                f'{_int(col.rows_read)} rows: run <code>socnav validate</code> on this folder.</p>')
    cfg = esc(json.dumps(manifest["config"], indent=1, sort_keys=True))
    return (f'<h1>Samples dataset <code>{esc(name)}</code></h1>{warn}'
            + table("overview", None, rows, num=())
            + f"<details><summary>build config</summary><pre>{cfg}</pre></details>")


def section_counts(manifest: dict[str, Any]) -> str:
    c = manifest["counts"]
    total = int(c["total"])
    cross: dict[tuple[str, str], int] = Counter()
    for f in manifest["files"]:
        if "family" in f and "split" in f:
            cross[(f["family"], f["split"])] += int(f["samples"])
    fams = sorted({k[0] for k in cross})
    splits = [s for s in ("train", "val", "test") if any(k[1] == s for k in cross)]
    splits += sorted({k[1] for k in cross} - set(splits))
    cross_rows = [(f, *(_int(cross.get((f, s), 0)) for s in splits), _int(sum(cross.get((f, s), 0) for s in splits)))
                  for f in fams]
    tag_rows = [(k, _int(v), _pct(v, total)) for k, v in sorted(c.get("by_tag", {}).items())]
    dropped = manifest.get("stats", {}).get("dropped", {})
    parts = [
        '<h2 id="counts">Counts</h2><div class="row">',
        "<div><h3>by family</h3>" + _count_table("counts-by_family", "family", c.get("by_family", {}), total) + "</div>",
        "<div><h3>by dataset</h3>" + _count_table("counts-by_dataset", "dataset", c.get("by_dataset", {}), total) + "</div>",
        "<div><h3>by split</h3>" + _count_table("counts-by_split", "split", c.get("by_split", {}), total) + "</div>",
        "<div><h3>family × split</h3>" + table("counts-family_split", ["family", *splits, "total"], cross_rows) + "</div>",
        "<div><h3>by tag</h3>" + table("counts-by_tag", ["tag", "samples", "share"], tag_rows) + "</div>",
    ]
    if dropped:
        parts.append("<div><h3>anchors dropped</h3>" + table("counts-dropped", ["reason", "anchors"],
                                                             [(k, _int(v)) for k, v in sorted(dropped.items())]) + "</div>")
    parts.append("</div>")
    return "".join(parts)


def section_categories(col: Collected) -> str:
    fams = list(col.families)
    total = sum(st.samples for st in col.families.values())
    all_counts: Counter[str] = sum((st.categories for st in col.families.values()), Counter())
    groups = [("CityWalker benchmark", "#9e9e9e", CITYWALKER_SHARES),
              ("this dataset", "#333333", {k: all_counts[k] / total for k in CATEGORIES} if total else {})]
    groups += [(f, family_colour(f, fams), {k: st.categories[k] / st.samples for k in CATEGORIES})
               for f, st in col.families.items() if st.samples]
    head = ["category", "CityWalker", "this dataset", *fams]
    rows = [(k, f"{100 * CITYWALKER_SHARES[k]:.0f} %", _pct(all_counts[k], total),
             *(_pct(col.families[f].categories[k], col.families[f].samples) for f in fams)) for k in CATEGORIES]
    return ('<h2 id="categories">Scenario categories</h2>'
            '<p class="note">CityWalker\'s test categories (its Table 1). <b>turn</b> and <b>detour</b> come from each '
            "sample's geometry (the last true waypoint more than 20° off straight ahead; more than 45° off the goal), "
            "<b>crossing</b>, <b>proximity</b> and <b>crowd</b> only from tags where a source has them, <b>other</b> is "
            "none of the five (see <code>socnav_data/categories.py</code>). A sample may be in several categories, so "
            "our shares may add up to more than 100 %.</p>"
            + svg_img(svg_category_bars(groups), "category shares against CityWalker's")
            + table("categories", head, rows))


def section_distributions(col: Collected) -> str:
    fams = list(col.families)
    parts = ['<h2 id="distributions">Distributions per family</h2><div class="row">']
    stat_rows = []
    for feat in FEATURES:
        hists = [col.families[f].hists[feat.name] for f in fams]
        if not any(h.count for h in hists):
            continue
        edges, counts, outside = display_bins(hists)
        series = [(f"{f} (n={_int(h.count)})", family_colour(f, fams), c) for f, h, c in zip(fams, hists, counts, strict=True)]
        cap = esc(feat.note)
        if outside:
            cap += f"; {_int(outside)} value(s) outside the drawn range (above the 99.9th percentile)"
        parts.append(f"<figure>{svg_img(svg_histogram(edges, series, f'{feat.label} ({feat.unit})'), feat.label)}"
                     f"<figcaption><b>{esc(feat.label)}</b>: {cap}.</figcaption></figure>")
        for f, h in zip(fams, hists, strict=True):
            if h.count:
                stat_rows.append((f"{feat.label} ({feat.unit})", f, _int(h.count), f"{h.mean:.3g}", f"{h.min:.3g}",
                                  f"{h.quantile(0.5):.3g}", f"{h.quantile(0.99):.3g}", f"{h.max:.3g}"))
    parts.append("</div>")
    head = ["quantity", "family", "values", "mean", "min", "median", "p99", "max"]
    parts.append(table("distributions", head, stat_rows, range(2, 8)))
    parts.append('<p class="note">Median and p99 are read from fine bins (0.1 m, 0.01 m/s, 0.5 deg/s).</p>')
    return "".join(parts)


def section_trajectories(col: Collected, max_rows: int) -> str:
    fams = list(col.families)
    parts = ['<h2 id="trajectories">Sample trajectories, top-down</h2>'
             f'<p class="note">Up to {max_rows} samples per family drawn uniformly (seeded), in the robot frame at t: '
             "x forward is up, y left is left. Blue: history positions P; coloured: future waypoints A from the robot "
             "at t; red dots: goals within the view; black triangle: the robot at t.</p><div class=\"row\">"]
    for f, st in col.families.items():
        items = st.sample.items
        parts.append(f"<figure>{svg_img(svg_top_down(items, family_colour(f, fams)), f'{f} trajectories')}"
                     f"<figcaption><b>{esc(f)}</b>: {len(items)} of {_int(st.samples)} samples</figcaption></figure>")
    parts.append("</div>")
    return "".join(parts)


def _thumb(data: bytes | None, w: int, h: int) -> str:
    tile = _tile(data or b"", h, w)  # a masked slot is drawn crossed out
    f = min(THUMB_H / tile.shape[0], THUMB_W / tile.shape[1])
    tw, th = max(1, int(round(tile.shape[1] * f))), max(1, int(round(tile.shape[0] * f)))
    return img("image/jpeg", encode_jpeg(resize_rgb(tile, tw, th, crop_to_aspect=False), quality=85),
               "masked" if data is None else "observation")


def section_observations(rows_by_family: dict[str, list[dict[str, Any]]]) -> str:
    slots = ["o(t-5)", "o(t-4)", "o(t-3)", "o(t-2)", "o(t-1)", "o(t)"]
    parts = ['<h2 id="observations">Sample observations</h2>'
             '<p class="note">Samples drawn uniformly per family (seeded): the six observations (masked slots crossed '
             "out) and the sample top-down (history blue, waypoints green, goal red or an arrow towards it).</p>"]
    for fam, rows in rows_by_family.items():
        parts.append(f'<h3>{esc(fam)}</h3><div class="scroll"><table class="obs" id="obs-{esc(fam)}"><thead><tr><th>sample</th>'
                     + "".join(f"<th>{s}</th>" for s in slots) + "<th>top-down</th></tr></thead><tbody>")
        for r in rows:
            top = img("image/png", encode_png(_top_down(r, TOP_DOWN_PX)), "top-down")
            label = (f'<code>{esc(r["key"])}</code><br>{esc(r["split"])}<br><span class="tags">'
                     f'{esc(" ".join(r["tags"]))}</span>')
            parts.append(f"<tr><td>{label}</td>" + "".join(f"<td>{_thumb(d, r['image_width'], r['image_height'])}</td>"
                                                           for d in r["obs"]) + f"<td>{top}</td></tr>")
        parts.append("</tbody></table></div>")
    return "".join(parts)


def section_skipped(manifest: dict[str, Any]) -> str:
    skipped = manifest["skipped"]
    if not skipped:
        return '<h2 id="skipped">Skipped inputs</h2><p>None: every input Episode was read.</p>'
    by_code: dict[str, list[dict[str, Any]]] = {}
    for s in skipped:
        by_code.setdefault(s["code"], []).append(s)
    parts = ['<h2 id="skipped">Skipped inputs</h2>',
             table("skipped", ["reason code", "inputs", "first inputs"],
                   [(code, _int(len(v)), ", ".join(s["item"] for s in v[:3]) + (" …" if len(v) > 3 else ""))
                    for code, v in sorted(by_code.items(), key=lambda kv: (-len(kv[1]), kv[0]))], num=(1,))]
    for code, v in sorted(by_code.items()):
        parts.append(f"<details><summary>{esc(code)}: {len(v)}</summary>"
                     + table(f"skipped-{code}", ["input", "reason"], [(s["item"], s["reason"]) for s in v[:200]], num=())
                     + (f"<p>… and {len(v) - 200} more</p>" if len(v) > 200 else "") + "</details>")
    return "".join(parts)


def _range(lo_hi: list[float], digits: str = ".4g") -> str:
    lo, hi = lo_hi
    return f"{lo:{digits}}" if lo == hi else f"{lo:{digits}}–{hi:{digits}}"


def section_scale(col: Collected, episodes: dict[str, dict[str, Any]], max_rows: int = 300) -> str:
    video = {ep: s for ep, s in col.scales.items() if s.family == "video"}
    parts = ['<h2 id="scale">Scale records</h2>'
             '<p class="note">How each Episode\'s trajectory got its metric scale, as its samples carry it '
             "(<code>scale_method</code>, <code>scale_m_per_unit</code>, <code>scale_confidence</code>)."]
    parts.append(" Relative uncertainty and cross-checks come from the Episodes' scale records."
                 if episodes else " Relative uncertainty (<code>uncertainty_rel</code>) and cross-checks live in the "
                 "Episodes' <code>episode.json</code>: pass their folders to show them.")
    parts.append("</p>")
    if video:
        parts.append(f"<h3>video Episodes ({len(video)}; lowest confidence first)</h3>")
        order = sorted(video.items(), key=lambda kv: (kv[1].confidence[0], kv[0]))
        rows = []
        for ep, s in order[:max_rows]:
            rec = episodes.get(ep, {})
            unc = rec.get("uncertainty_rel")
            checks = "; ".join(f"{c.get('method')} {c.get('metres_per_unit', float('nan')):.4g} "
                               f"{'agrees' if c.get('agrees') else 'disagrees'}" for c in rec.get("checks", []))
            rows.append((ep, s.dataset, ", ".join(sorted(s.methods)), _range(s.m_per_unit), _range(s.confidence, ".3f"),
                         "–" if unc is None else f"{100 * float(unc):.1f} %", checks or "–", _int(s.samples)))
        parts.append(table("scale-video", ["episode", "dataset", "method", "m per unit", "confidence", "uncertainty (1σ)",
                                           "cross-checks", "samples"], rows, (3, 4, 5, 7)))
        if len(order) > max_rows:
            parts.append(f"<p>… and {len(order) - max_rows} more Episodes</p>")
    else:
        parts.append("<p>No video Episodes in this dataset.</p>")
    summary: dict[tuple[str, str, str], list[Scale]] = {}
    for s in col.scales.values():
        summary.setdefault((s.family, s.dataset, ", ".join(sorted(s.methods))), []).append(s)
    rows = [(f, d, m, _int(len(v)), _int(sum(s.samples for s in v)),
             _range([min(s.m_per_unit[0] for s in v), max(s.m_per_unit[1] for s in v)]),
             _range([min(s.confidence[0] for s in v), max(s.confidence[1] for s in v)], ".3f"))
            for (f, d, m), v in sorted(summary.items())]
    head = ["family", "dataset", "method", "episodes", "samples", "m per unit", "confidence"]
    parts.append("<h3>all families, by method</h3>" + table("scale-methods", head, rows, range(3, 7)))
    return "".join(parts)


def _load_stats(dataset_dir: Path) -> tuple[dict[str, Any] | None, str | None]:
    """(stats.json content or None, a note for the reader: stale, unreadable, or None when fine).

    The stats stage (`socnav_data.stats`) is imported only here and only when stats.json exists; without
    it the file is read as plain JSON."""
    path = dataset_dir / "stats.json"
    if not path.is_file():
        return None, None
    try:
        try:
            from .stats import read_stats, stale_files
        except ImportError:
            return json.loads(path.read_text()), None
        stats = read_stats(dataset_dir)
        stale = stale_files(dataset_dir, stats)
    except (SocnavError, OSError, ValueError, KeyError, TypeError) as exc:
        return None, f"stats.json is there but unreadable: {exc}"
    note = (f"stats.json does not cover the shards the manifest lists ({len(stale)} differ, e.g. {stale[0]}): "
            "rerun socnav stats") if stale else None
    return stats, note


def _stat(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_stat(x) for x in v) + "]"
    if isinstance(v, bool) or v is None:
        return "–" if v is None else str(v)
    if isinstance(v, int):
        return f"{v:,}"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def section_stats(stats: dict[str, Any] | None, note: str | None) -> str:
    head_html = '<h2 id="stats">Feature statistics (stats.json)</h2>'
    if stats is None:
        return (head_html + '<p class="note">' + esc(note or "No stats.json in this folder: run socnav stats "
                                                      "DATASET for exact moments and quantiles of every feature.") + "</p>")
    features = stats.get("features", {}) if isinstance(stats, dict) else {}
    qs: set[str] = set()
    rows_in: list[tuple[str, str, dict[str, Any]]] = []
    for name in sorted(features):
        ent = features[name] if isinstance(features[name], dict) else {}
        unit = ent.get("unit")
        label = f"{name} ({unit})" if unit else name
        groups = [("all", ent.get("all"))] + sorted((ent.get("by_family") or {}).items())
        for group, rec in groups:
            if isinstance(rec, dict):
                rows_in.append((label, group, rec))
                qs.update((rec.get("quantiles") or {}).keys())

    def qkey(q: str) -> float:
        try:
            return float(q)
        except ValueError:
            return math.inf

    qnames = sorted(qs, key=lambda q: (qkey(q), q))
    rows = [(n, g, _stat(r.get("count")), _stat(r.get("mean")), _stat(r.get("std")), _stat(r.get("min")),
             *(_stat((r.get("quantiles") or {}).get(q)) for q in qnames), _stat(r.get("max"))) for n, g, r in rows_in]
    head = ["feature", "group", "count", "mean", "std", "min", *(f"q{q}" for q in qnames), "max"]
    warn = f'<p class="warn">{esc(note)}</p>' if note else ""
    return (head_html + warn + '<p class="note">Exact moments and sketch quantiles written by the stats stage '
            "(vectors as [x, y]).</p>" + '<div class="scroll">' + table("stats", head, rows, range(2, len(head))) + "</div>")


def _manifest_scales(manifest: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Episode id -> scale record, where the manifest's input entries carry one (`inputs[i]["scale"]`)."""
    return {str(i["id"]): i["scale"] for i in manifest.get("inputs", []) if isinstance(i.get("scale"), dict)}


def _episode_scales(paths: Sequence[Path]) -> dict[str, dict[str, Any]]:
    """Episode id -> the scale record of its episode.json, for Episodes under `paths`."""
    from .episode import find_episodes

    out: dict[str, dict[str, Any]] = {}
    for d in find_episodes(paths) if paths else []:
        try:
            rec = json.loads((d / "episode.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict) and isinstance(rec.get("scale"), dict) and "id" in rec:
            out[str(rec["id"])] = rec["scale"]
    return out


def build_report(
    dataset_dir: Path,
    *,
    seed: int = 0,
    max_rows_plotted: int = 200,
    observation_rows_per_family: int = 4,
    episodes: Sequence[Path] = (),
    progress: bool = False,
) -> str:
    """The HTML text of the review page of a point-goal samples dataset.

    Args:
        dataset_dir: the output folder of build-samples (`_manifest.json` + `{family}/{split}-*.parquet`).
        seed: seeds the row sample of the trajectory plots and the observation grid.
        max_rows_plotted: samples per family drawn in the top-down trajectory plot.
        observation_rows_per_family: samples per family in the observation grid (a subset of those drawn).
        episodes: optional Episode folders (or folders of them) to show the video scale records'
            uncertainty and cross-checks; matched by Episode id, the rest ignored.
        progress: show a progress bar over shard files.

    Raises `NotASamplesDatasetError` for another folder, `ShardError` for an unreadable shard.
    """
    dataset_dir = Path(dataset_dir)
    manifest = samples_manifest(dataset_dir)
    files = sorted(f["path"] for f in manifest["files"] if f["path"].endswith(".parquet"))
    col = collect(dataset_dir, files, seed=seed, max_rows_plotted=max_rows_plotted, progress=progress)
    picks = [(f, st.sample.first(observation_rows_per_family)) for f, st in col.families.items()]
    flat = observation_rows(dataset_dir, files, [p for _, ps in picks for p in ps])
    rows_by_family, i = {}, 0
    for f, ps in picks:
        rows_by_family[f], i = flat[i : i + len(ps)], i + len(ps)
    stats, stats_note = _load_stats(dataset_dir)
    name = dataset_dir.resolve().name
    nav = "".join(f'<a href="#{a}">{t}</a>' for a, t in (
        ("counts", "counts"), ("categories", "categories"), ("distributions", "distributions"),
        ("trajectories", "trajectories"), ("observations", "observations"), ("skipped", "skipped"),
        ("scale", "scale"), ("stats", "statistics")))
    body = [
        section_overview(name, manifest, col), section_counts(manifest), section_categories(col),
        section_distributions(col), section_trajectories(col, max_rows_plotted), section_observations(rows_by_family),
        section_skipped(manifest), section_scale(col, {**_manifest_scales(manifest), **_episode_scales(episodes)}),
        section_stats(stats, stats_note),
    ]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>socnav report: {esc(name)}</title><style>{CSS}</style></head>"
            f"<body><main><nav>{nav}</nav>" + "\n".join(body) + "</main></body></html>\n")


def write_report(dataset_dir: Path, out_path: Path, **kwargs: Any) -> Path:
    """Write `build_report(dataset_dir, **kwargs)` to `out_path` atomically (temporary name, fsync, rename)."""
    out_path = Path(out_path)
    text = build_report(dataset_dir, **kwargs)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(out_path, text, "the report")
