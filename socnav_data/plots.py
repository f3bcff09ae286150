"""Pictures where a picture beats a table: a contact sheet of point-goal samples.

Each sample is one band: its six observations (masked slots crossed out) and a top-down view of the
robot frame at t (x forward = up, y left = left) with history (blue), future waypoints (green) and the
goal (red; an arrow at the border when it lies outside the view). Drawn with OpenCV, written as PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .io.jpeg import decode_rgb
from .io.shards import read_columns, read_rows

TILE_H = 120
VIEW_M = 8.0  # half-width of the top-down view, metres


def _tile(data: bytes, h: int, w: int) -> np.ndarray:
    if not data:
        img = np.full((h, w, 3), 60, np.uint8)
        cv2.line(img, (0, 0), (w - 1, h - 1), (120, 120, 120), 2)
        cv2.line(img, (0, h - 1), (w - 1, 0), (120, 120, 120), 2)
        return img
    return decode_rgb(data)


def _top_down(row: dict[str, Any], size: int) -> np.ndarray:
    img = np.full((size, size, 3), 250, np.uint8)
    px = size / (2 * VIEW_M)

    def to_px(x: float, y: float) -> tuple[int, int]:  # robot frame -> pixel (x up, y left)
        return int(size / 2 - y * px), int(size / 2 - x * px)

    for r in range(1, int(VIEW_M) + 1):
        cv2.circle(img, (size // 2, size // 2), int(r * px), (225, 225, 225), 1)
    for key, mask, colour in (("history_xy_m", "history_mask", (40, 90, 220)), ("future_xy_m", "future_mask", (30, 160, 60))):
        pts = [to_px(*p) for p, ok in zip(row[key], row[mask], strict=True) if ok]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2)
        for p in pts:
            cv2.circle(img, p, 3, colour, -1)
    gx, gy = row["goal_xy_m"]
    dist = float(np.hypot(gx, gy))
    if dist <= VIEW_M:
        cv2.drawMarker(img, to_px(gx, gy), (220, 40, 40), cv2.MARKER_STAR, 14, 2)
    else:  # goal outside the view: an arrow pointing at it from the border
        ex, ey = gx / dist * VIEW_M * 0.9, gy / dist * VIEW_M * 0.9
        cv2.arrowedLine(img, to_px(ex * 0.7, ey * 0.7), to_px(ex, ey), (220, 40, 40), 2, tipLength=0.4)
    cv2.arrowedLine(img, to_px(0, 0), to_px(1.0, 0), (0, 0, 0), 2, tipLength=0.3)  # robot heading
    cv2.putText(img, f"goal {dist:.1f} m", (4, size - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return img


def contact_sheet(rows: list[dict[str, Any]], out_path: Path) -> Path:
    """Write a PNG with one band per sample row (rows as read from a shard); returns `out_path`."""
    bands = []
    for row in rows:
        h, w = int(row["image_height"]), int(row["image_width"])
        scale = TILE_H / h
        tiles = [cv2.resize(_tile(row[f"obs_jpeg_{k}"], h, w), (int(w * scale), TILE_H)) for k in range(6)]
        band = np.hstack(tiles + [_top_down(row, TILE_H)])
        label = f"{row['key']}  {row['split']}  {' '.join(row['tags'])}"
        strip = np.full((18, band.shape[1], 3), 255, np.uint8)
        cv2.putText(strip, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1)
        bands.append(np.vstack([strip, band]))
    width = max(b.shape[1] for b in bands)
    sheet = np.vstack([np.pad(b, ((0, 0), (0, width - b.shape[1]), (0, 0)), constant_values=255) for b in bands])
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{out_path}: cannot write PNG")
    return out_path


SHOWCASE_TAGS = ("stationary", "turning", "history_padded", "arrived")


def pick_rows(folder: Path, n: int, seed: int = 0, split: str | None = None, keys: list[str] | None = None,
              episodes: list[str] | None = None, files: list[Path] | None = None) -> list[dict[str, Any]]:
    """Up to n sample rows of a dataset: one for each showcase tag present, the rest drawn (seeded);
    with `keys`, exactly those samples (in that order; unknown keys are left out, the caller says so);
    with `episodes`, drawn from those Episodes only.

    Reads only the `key`, `episode_id` and `tags` columns to choose, then only the chosen rows' row groups.
    """
    if files is None:
        files = sorted(p for p in Path(folder).rglob("*.parquet") if not p.name.startswith("."))
    if split:
        files = [p for p in files if p.name.startswith(f"{split}-")]
    index: list[tuple[int, int, list[str]]] = []  # (file, row, tags)
    where: dict[str, int] = {}  # key -> position in index
    for fi, f in enumerate(files):
        cols = read_columns(f, ["key", "episode_id", "tags"])
        for r, (key, ep, tags) in enumerate(zip(cols["key"], cols["episode_id"], cols["tags"], strict=True)):
            if episodes and ep not in episodes:
                continue
            where[key] = len(index)
            index.append((fi, r, tags))
    if keys:
        chosen = [where[k] for k in keys if k in where]
    elif not index:
        return []
    else:
        chosen = []
        for tag in SHOWCASE_TAGS:
            tagged = [i for i, (_, _, t) in enumerate(index) if tag in t and i not in chosen]
            if tagged and len(chosen) < n:
                chosen.append(tagged[len(tagged) // 2])
        rest = [i for i in np.random.default_rng(seed).permutation(len(index)) if i not in chosen]
        chosen.extend(int(i) for i in rest[: max(0, n - len(chosen))])
    by_file: dict[int, list[int]] = {}
    for i in sorted(chosen):
        by_file.setdefault(index[i][0], []).append(index[i][1])
    rows = {(fi, r): row for fi, rs in by_file.items() for r, row in zip(rs, read_rows(files[fi], rs), strict=True)}
    return [rows[index[i][:2]] for i in (chosen if keys else sorted(chosen))]


PANEL = 360
SEGMENT_COLOURS = ((40, 90, 220), (30, 160, 60), (150, 60, 200), (20, 150, 170), (200, 120, 20), (90, 90, 90))


def _panel(episodes: list[Any], size: int = PANEL) -> np.ndarray:
    """One recording top-down (world frame, north-up as x right / y up): a colour per Episode,
    stationary spans in orange, each start a dot, the scale in metres."""
    img = np.full((size, size, 3), 250, np.uint8)
    xs = np.concatenate([e.poses.x_m for e in episodes])
    ys = np.concatenate([e.poses.y_m for e in episodes])
    span = max(float(xs.max() - xs.min()), float(ys.max() - ys.min()), 1.0)
    margin = 24
    px = (size - 2 * margin) / span
    cx, cy = (xs.max() + xs.min()) / 2, (ys.max() + ys.min()) / 2

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.stack([size / 2 + (x - cx) * px, size / 2 - (y - cy) * px], axis=1).astype(np.int32)

    for k, e in enumerate(episodes):
        colour = SEGMENT_COLOURS[k % len(SEGMENT_COLOURS)]
        pts = to_px(e.poses.x_m, e.poses.y_m)
        cv2.polylines(img, [pts], False, colour, 2)
        cv2.circle(img, tuple(int(v) for v in pts[0]), 4, colour, -1)
        t = e.poses.stamp_ns
        for tag in e.meta.tags:
            if tag.name == "stationary":
                i = int(np.searchsorted(t, (tag.start_ns + tag.end_ns) // 2))
                cv2.circle(img, tuple(int(v) for v in pts[min(i, len(pts) - 1)]), 7, (240, 150, 20), 2)
    bar_m = float(10 ** np.floor(np.log10(span / 3)))
    cv2.line(img, (margin, size - 10), (margin + int(bar_m * px), size - 10), (0, 0, 0), 2)
    cv2.putText(img, f"{bar_m:g} m", (margin + int(bar_m * px) + 4, size - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return img


def trajectory_sheet(episode_dirs: list[Path], out_path: Path, max_recordings: int = 12, columns: int = 4) -> Path | None:
    """A PNG with one top-down panel per recording (up to `max_recordings`), its Episodes in colours.

    The picture to check a conversion at a glance: where it was split, where the robot stopped.
    Returns `out_path`, or None when there is nothing to draw.
    """
    from .episode import read_episode

    by_rec: dict[str, list[Any]] = {}
    for d in sorted(episode_dirs):
        ep = read_episode(d)
        if len(by_rec) >= max_recordings and ep.meta.recording_id not in by_rec:
            continue
        by_rec.setdefault(ep.meta.recording_id, []).append(ep)
    if not by_rec:
        return None
    panels = []
    for rec, eps in sorted(by_rec.items()):
        eps.sort(key=lambda e: int(e.poses.stamp_ns[0]))
        body = _panel(eps)
        frames = sum(len(e.frame_stamp_ns) for e in eps)
        dur = sum((e.poses.stamp_ns[-1] - e.poses.stamp_ns[0]) / 1e9 for e in eps)
        label = np.full((34, PANEL, 3), 255, np.uint8)
        cv2.putText(label, rec[:48], (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(label, f"{len(eps)} episode(s)  {dur:.0f} s  {frames} frames  (orange: stops)", (4, 28),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1)
        panels.append(np.vstack([label, body]))
    blank = np.full_like(panels[0], 255)
    rows = [panels[i : i + columns] for i in range(0, len(panels), columns)]
    sheet = np.vstack([np.hstack(r + [blank] * (min(columns, len(panels)) - len(r))) for r in rows])
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{out_path}: cannot write PNG")
    return out_path


def training_curves(metrics_jsonl: Path, out: Path, width: int = 720, height: int = 320) -> Path:
    """Curves of a training run (`metrics.jsonl`) as a PNG: total and main loss per step on a log scale, or
    for a SAFE-GRPO run (rows with `reward_total`) the mean rollout reward and its social term, linear."""
    import json

    rows = [json.loads(line) for line in Path(metrics_jsonl).read_text().splitlines() if line.strip()]
    img = np.full((height, width, 3), 255, np.uint8)
    pad_l, pad_r, pad_t, pad_b = 60, 20, 20, 40
    cv2.rectangle(img, (pad_l, pad_t), (width - pad_r, height - pad_b), (200, 200, 200), 1)
    rl = bool(rows) and "reward_total" in rows[0]
    if rows:
        steps = np.array([r["step"] for r in rows], dtype=np.float64)
        if rl:
            series = {"reward_total": (40, 160, 60), "reward_social": (40, 120, 220)}
            vals = {k: np.array([r[k] for r in rows], dtype=np.float64) for k in series}
        else:
            series = {"loss": (200, 60, 40), "main": (40, 120, 220)}
            vals = {k: np.log10(np.maximum([r[k] for r in rows], 1e-6)) for k in series}
        lo = min(v.min() for v in vals.values())
        hi = max(max(v.max() for v in vals.values()), lo + 1e-3)
        s0, s1 = steps.min(), max(steps.max(), steps.min() + 1)

        def xy(s: np.ndarray, v: np.ndarray) -> np.ndarray:
            x = pad_l + (s - s0) / (s1 - s0) * (width - pad_l - pad_r)
            y = height - pad_b - (v - lo) / (hi - lo) * (height - pad_t - pad_b)
            return np.stack([x, y], axis=1).astype(np.int32)

        for k, colour in series.items():
            cv2.polylines(img, [xy(steps, vals[k])], False, colour, 1, cv2.LINE_AA)
        for i, (k, colour) in enumerate(series.items()):
            cv2.putText(img, k, (width - pad_r - 120, pad_t + 18 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
        for v in (lo, hi):
            cv2.putText(img, f"{v if rl else 10 ** v:.3g}", (4, int(xy(np.array([s0]), np.array([v]))[0, 1]) + 4),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 80, 80), 1)
        what = "mean rollout reward" if rl else "loss, log scale"
        cv2.putText(img, f"step {int(s0)}..{int(s1)} ({what})", (pad_l, height - 12),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (80, 80, 80), 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return out


def views_sheet(episode_dirs: list[Path], out_path: Path, palette: np.ndarray, n: int = 4) -> Path | None:
    """Rendered Episodes at a glance: per Episode (up to `n`, spread over the list) its middle frame beside
    its class-id map in `palette` colours ([K, 3] uint8 by class id). None when no Episode has frames."""
    rows = []
    step = max(1, len(episode_dirs) // n)
    for ep in episode_dirs[::step][:n]:
        frames = sorted((ep / "frames").glob("*.jpg"))
        if not frames:
            continue
        mid = frames[len(frames) // 2]
        rgb = decode_rgb(mid.read_bytes())
        ids = cv2.imread(str(ep / "classes" / f"{mid.stem}.png"), cv2.IMREAD_UNCHANGED)
        rows.append(np.concatenate([rgb, palette[np.clip(ids, 0, len(palette) - 1)]], axis=1) if ids is not None else rgb)
    if not rows:
        return None
    width = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows], axis=0)
    out_path = Path(out_path)
    cv2.imwrite(str(out_path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out_path


def polygon_sheet(rows: list[dict[str, Any]], out_path: Path, columns: int = 3) -> Path | None:
    """Traversability rows (`sample.traversability.v1`) drawn: each image with its polygons, traversable
    ones filled green at half opacity and outlined, non-traversable ones (holes) outlined red."""
    tiles = []
    for row in rows:
        img = decode_rgb(row["image_jpeg"])
        over = img.copy()
        for label, xy in zip(row["polygon_label"], row["polygon_xy_px"], strict=True):
            pts = np.round(np.asarray(xy, dtype=np.float64)).astype(np.int32).reshape(-1, 1, 2)
            if label == "non_traversable":
                cv2.polylines(img, [pts], True, (230, 40, 40), 1, cv2.LINE_AA)
            else:
                cv2.fillPoly(over, [pts], (40, 220, 60))
                cv2.polylines(img, [pts], True, (20, 160, 40), 1, cv2.LINE_AA)
        tiles.append(cv2.addWeighted(img, 0.6, over, 0.4, 0.0))
    if not tiles:
        return None
    h, w = max(t.shape[0] for t in tiles), max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, h - t.shape[0]), (0, w - t.shape[1]), (0, 0))) for t in tiles]
    tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % columns)
    sheet = np.concatenate([np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)], axis=0)
    out_path = Path(out_path)
    cv2.imwrite(str(out_path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out_path


def stack_pictures(pictures: list[Path], out_path: Path, width: int = 960) -> Path:
    """Pictures (PNG files) one above the other, each scaled to `width`, into one PNG."""
    tiles = []
    for pic in pictures:
        img = cv2.imread(str(pic), cv2.IMREAD_COLOR)
        if img is None:
            raise OSError(f"{pic}: cannot read PNG")
        tiles.append(cv2.resize(img, (width, max(1, round(img.shape[0] * width / img.shape[1]))), interpolation=cv2.INTER_AREA))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), np.concatenate(tiles, axis=0)):
        raise OSError(f"{out_path}: cannot write PNG")
    return out_path
