"""The HTML report of a samples dataset: sections, numbers, escaping, determinism, typed errors; a slow test
loads it in headless Chromium (Chrome DevTools protocol over a pipe) and checks every image renders."""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import subprocess
import time
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from pipelines import build_samples
from pipelines import report as report_stage
from socnav_data.categories import CATEGORIES, categories_of
from socnav_data.errors import NotASamplesDatasetError
from socnav_data.io.shards import read_columns
from socnav_data.manifest import read_manifest, write_json_atomic
from socnav_data.report import (
    CITYWALKER_SHARES,
    StreamHist,
    build_report,
    display_bins,
    step_values,
    write_report,
)
from socnav_data.synthetic import WalkSpec, make_episode

WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)
SECTIONS = ("counts", "categories", "distributions", "trajectories", "observations", "skipped", "scale", "stats")
CHROMIUM = Path("/usr/bin/chromium")


def _video_episode(root: Path) -> Path:
    """A synthetic Episode dressed as a video Episode with an SfM scale record."""
    ep = make_episode(root, "street_s00", seed=7, spec=WALK, dataset="web_video", recording_id="street")
    meta = json.loads((ep / "episode.json").read_text())
    meta["family"] = "video"
    meta["scale"] = {"method": "camera_height", "metres_per_unit": 1.4, "confidence": 0.67, "uncertainty_rel": 0.1,
                     "checks": [{"method": "walking_speed", "metres_per_unit": 1.39, "agrees": True}]}
    (ep / "episode.json").write_text(json.dumps(meta, indent=1))
    return ep


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("report_episodes")
    for i, rec in enumerate(("rec_a", "rec_a", "rec_b")):
        make_episode(root, f"walk_{i}", seed=i + 1, spec=WALK, recording_id=rec)
    _video_episode(root)
    bad = root / "broken_ep"
    bad.mkdir()
    (bad / "episode.json").write_text("{not json")
    return root


@pytest.fixture(scope="module")
def dataset(episodes, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report_ds") / "samples"
    build_samples.run(build_samples.PRESETS["small"], [episodes], out, progress=False)
    return out


@pytest.fixture(scope="module")
def page(dataset, episodes) -> str:
    return build_report(dataset, episodes=[episodes])


class Tables(HTMLParser):
    """Cell texts of every <table id=...> of a page: {id: [[cell, ...], ...]} (header row included)."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.images: list[str] = []
        self._id: str | None = None
        self._cell: list[str] | None = None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._id = a.get("id")
            self.tables[self._id] = []
        elif tag == "tr" and self._id is not None:
            self.tables[self._id].append([])
        elif tag in ("td", "th") and self._id is not None:
            self._cell = []
        elif tag == "img":
            self.images.append(a.get("src", ""))

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._id is not None:
            self.tables[self._id][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._id = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _num(cell: str) -> int:
    return int(cell.replace(",", ""))


def test_sections_and_self_contained(page):
    for sid in SECTIONS:
        assert f'id="{sid}"' in page, sid
    assert "Content-Security-Policy" in page and "default-src 'none'" in page
    assert "<script" not in page.lower()
    assert not re.search(r'(src|href)="(https?:)?//', page)  # no external resource of any kind
    t = Tables(page)
    assert t.images and all(src.startswith("data:image/") for src in t.images)
    assert len(t.images) > 4 + 3 * 7  # category bars, 4 histograms, top-downs, observation grid


def test_counts_match_manifest(dataset, page):
    m = read_manifest(dataset)
    t = Tables(page)
    for by in ("by_family", "by_dataset", "by_split"):
        rows = {r[0]: _num(r[1]) for r in t.tables[f"counts-{by}"][1:]}
        assert rows == m["counts"][by], by
    cross = {r[0]: _num(r[-1]) for r in t.tables["counts-family_split"][1:]}
    assert cross == m["counts"]["by_family"]
    overview = {r[0]: r[1] for r in t.tables["overview"]}
    assert _num(overview["samples"]) == m["counts"]["total"]
    assert overview["config hash"] == m["config_hash"]
    assert 'class="warn"' not in page  # shards and manifest agree: no warning


def test_category_shares(dataset, page):
    """Our share per category is what categories_of gives over every row; CityWalker's are the paper's."""
    counts, n = dict.fromkeys(CATEGORIES, 0), 0
    for f in read_manifest(dataset)["files"]:
        c = read_columns(dataset / f["path"], ["tags", "future_xy_m", "future_mask", "goal_xy_m"])
        cats = categories_of(c["tags"], np.array(c["future_xy_m"]), np.array(c["future_mask"]), np.array(c["goal_xy_m"]))
        for cs in cats:
            for k in cs:
                counts[k] += 1
        n += len(cats)
    rows = {r[0]: r for r in Tables(page).tables["categories"][1:]}
    assert list(rows) == list(CATEGORIES)
    for k in CATEGORIES:
        assert rows[k][1] == f"{100 * CITYWALKER_SHARES[k]:.0f} %"
        assert rows[k][2] == f"{100 * counts[k] / n:.1f} %"


def test_scale_records_and_skipped(dataset, episodes, page, tmp_path):
    t = Tables(page)
    video = t.tables["scale-video"]
    assert video[1][:5] == ["street_s00", "web_video", "camera_height", "1.4", "0.670"]
    assert video[1][5] == "10.0 %" and "walking_speed 1.39 agrees" in video[1][6]
    methods = {r[2] for r in t.tables["scale-methods"][1:]}
    assert methods == {"camera_height", "synthetic"}
    # Without the Episode folders: the manifest's input entries carry each Episode's scale record.
    assert all("scale" in inp for inp in read_manifest(dataset)["inputs"])
    bare = Tables(build_report(dataset)).tables["scale-video"]
    assert bare[1][:6] == video[1][:6]
    # Or from the manifest, where its input entries carry the Episodes' scale records.
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    m = read_manifest(ds)
    for inp in m["inputs"]:
        if inp["id"] == "street_s00":
            inp["scale"] = {"method": "camera_height", "metres_per_unit": 1.4, "confidence": 0.67, "uncertainty_rel": 0.25}
    write_json_atomic(ds / "_manifest.json", m)
    assert Tables(build_report(ds)).tables["scale-video"][1][5] == "25.0 %"
    skipped = {r[0]: r for r in t.tables["skipped"][1:]}
    codes = {s["code"] for s in read_manifest(dataset)["skipped"]}
    assert codes and set(skipped) == codes
    assert any("broken_ep" in r[2] for r in skipped.values())


def test_text_is_escaped(dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    m = read_manifest(ds)
    m["skipped"].append({"item": "<img src=x onerror=alert(1)>", "code": "bad_episode", "reason": 'a "quoted" & <b>bold</b>'})
    write_json_atomic(ds / "_manifest.json", m)
    text = build_report(ds)
    assert "<img src=x" not in text and "<b>bold</b>" not in text
    assert "&lt;img src=x onerror=alert(1)&gt;" in text
    assert "a &quot;quoted&quot; &amp; &lt;b&gt;bold&lt;/b&gt;" in text


def test_deterministic_and_atomic(dataset, tmp_path):
    a = write_report(dataset, tmp_path / "a.html", seed=3)
    b = write_report(dataset, tmp_path / "b.html", seed=3)
    assert a.read_bytes() == b.read_bytes() == build_report(dataset, seed=3).encode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html", "b.html"]  # no temporary left
    # The seed picks the rows shown (few plotted, so another seed picks others).
    assert build_report(dataset, seed=0, max_rows_plotted=3) != build_report(dataset, seed=1, max_rows_plotted=3)


def test_observation_grid_reads_either_layout(dataset, episodes, tmp_path):
    """v1 (six JPEG columns) and v2 (frame pool per row group) shards show the same observations."""
    v1 = tmp_path / "v1"
    build_samples.run(replace(build_samples.PRESETS["small"], layout="per_sample"), [episodes], v1, progress=False)
    assert read_manifest(v1)["kind"] == "sample.point_goal.v1"
    assert read_manifest(dataset)["kind"] == "sample.point_goal.v2"
    for ds in (v1, dataset):
        text = build_report(ds)
        tables = Tables(text).tables
        assert set(k for k in tables if k.startswith("obs-")) == {"obs-sim", "obs-video"}
        rows = sum(len(v) - 1 for k, v in tables.items() if k.startswith("obs-"))
        assert rows == 8 and all(len(r) == 8 for r in tables["obs-sim"])
        assert text.count('alt="observation"') + text.count('alt="masked"') == 6 * rows
        assert text.count('alt="observation"') > text.count('alt="masked"')


def test_wrong_folder_is_refused(dataset, episodes, tmp_path):
    with pytest.raises(NotASamplesDatasetError, match="build-samples"):
        build_report(episodes)
    with pytest.raises(NotASamplesDatasetError, match="no such folder"):
        report_stage.run(tmp_path / "nowhere", progress=False)
    other = tmp_path / "other"
    other.mkdir()
    m = read_manifest(dataset)
    write_json_atomic(other / "_manifest.json", {**m, "stage": "plan_trajectories", "kind": "trajectory.v1"})
    with pytest.raises(NotASamplesDatasetError, match="plan_trajectories") as exc:
        report_stage.run(other, progress=False)
    assert exc.value.code == "not_a_samples_dataset"


def test_stage_run_default_path(dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    res = report_stage.run(ds, progress=False)
    assert (ds / "report.html").is_file() and res.counts["samples"] == read_manifest(ds)["counts"]["total"]
    assert res.summary.startswith("report: samples=") and "report.html" in res.summary
    out = report_stage.run(ds, tmp_path / "x" / "r.html", progress=False)
    assert (tmp_path / "x" / "r.html").read_bytes() == (ds / "report.html").read_bytes()
    assert out.out_dir == tmp_path / "x"


def _stats_doc() -> dict:
    s = {"count": 3, "mean": 1.5, "std": 0.5, "min": 1.0, "max": 2.0, "quantiles": {"0.5": 1.5, "0.01": 1.0}}
    return {"features": {"goal_path_m": {"unit": "m", "all": s, "by_family": {"sim": s}},
                         "goal_xy_m": {"unit": "m", "all": {**s, "mean": [1.0, -0.25]}, "by_family": {}}}}


def test_stats_table_when_present(dataset, tmp_path, monkeypatch):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    (ds / "stats.json").unlink(missing_ok=True)  # build-samples may write one: start without
    assert "No stats.json" in build_report(ds)
    (ds / "stats.json").write_text(json.dumps(_stats_doc()))
    monkeypatch.setitem(__import__("sys").modules, "socnav_data.stats", None)  # the stats stage absent
    rows = Tables(build_report(ds)).tables["stats"]
    assert rows[0][:6] == ["feature", "group", "count", "mean", "std", "min"] and rows[0][6:8] == ["q0.01", "q0.5"]
    assert rows[1][:2] == ["goal_path_m (m)", "all"] and rows[2][:2] == ["goal_path_m (m)", "sim"]
    assert rows[3][3] == "[1, -0.25]"


def test_stats_table_from_stats_stage(dataset, tmp_path):
    pytest.importorskip("socnav_data.stats")
    from pipelines import dataset_stats

    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    dataset_stats.run(ds, image_samples=0, progress=False)
    t = Tables(build_report(ds)).tables["stats"]
    assert any(r[0].startswith("goal_path_m") and r[1] == "all" for r in t[1:])


def test_step_values_hand_computed():
    anchor = np.array([0])
    ns = np.array([[1_000_000_000, 2_000_000_000, 4_000_000_000]])
    xy = np.array([[[1.0, 0.0], [1.0, 1.0], [9.0, 9.0]]])
    yaw = np.array([[0.0, np.pi / 2, 0.0]])
    speed, rate = step_values(anchor, ns, xy, yaw, np.array([[True, True, False]]))
    np.testing.assert_allclose(speed, [1.0, 1.0])
    np.testing.assert_allclose(rate, [0.0, 90.0])
    # Wrapping: from +170 deg to -170 deg in 1 s is +20 deg/s, not -340.
    _, rate = step_values(np.array([0]), np.array([[1_000_000_000, 2_000_000_000]]), np.zeros((1, 2, 2)),
                          np.radians([[170.0, -170.0]]), np.array([[True, True]]))
    np.testing.assert_allclose(rate, [170.0, 20.0])


def test_stream_hist_and_display_bins():
    rng = np.random.default_rng(0)
    v = rng.uniform(0, 10, 5000)
    a, b = StreamHist(0, 100, 0.1), StreamHist(0, 100, 0.1)
    a.add(v[:3000])
    b.add(v[3000:])
    a.merge(b)
    assert a.count == 5000 and a.min == v.min() and a.max == v.max()
    assert abs(a.mean - v.mean()) < 1e-9 and abs(a.quantile(0.5) - np.median(v)) <= 0.1
    edges, counts, outside = display_bins([a])
    assert edges[0] == 0 and len(counts[0]) == len(edges) - 1 <= 40
    assert counts[0].sum() + outside == 5000 and outside <= 5


def _cdp_page(html_path: Path, profile: Path, screenshot: Path | None = None, timeout_s: float = 60.0) -> dict:
    """Load a page in headless Chromium over the DevTools protocol (a pipe on fds 3/4, no extra package):
    returns the console/log entries, uncaught exceptions, image states and Chromium's own CONSOLE lines."""
    r_in, w_in = os.pipe()
    r_out, w_out = os.pipe()
    args = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
            f"--user-data-dir={profile}", "--remote-debugging-pipe", "--enable-logging=stderr", "--v=0",
            "--window-size=1320,1000", "about:blank"]

    def child_fds() -> None:
        os.dup2(r_in, 3)
        os.dup2(w_out, 4)

    proc = subprocess.Popen(args, pass_fds=(3, 4), preexec_fn=child_fds, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    os.close(r_in)
    os.close(w_out)
    buf, events, next_id = b"", [], [0]
    deadline = time.monotonic() + timeout_s

    def recv() -> dict:
        nonlocal buf
        while b"\0" not in buf:
            ready, _, _ = select.select([r_out], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise TimeoutError("chromium did not answer in time")
            chunk = os.read(r_out, 1 << 20)
            if not chunk:
                raise EOFError("chromium closed the pipe")
            buf += chunk
        msg, buf = buf.split(b"\0", 1)
        return json.loads(msg)

    def call(method: str, params: dict | None = None, session: str | None = None) -> dict:
        next_id[0] += 1
        msg = {"id": next_id[0], "method": method, "params": params or {}, **({"sessionId": session} if session else {})}
        os.write(w_in, json.dumps(msg).encode() + b"\0")
        while True:
            m = recv()
            if m.get("id") == next_id[0]:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]
            events.append(m)

    try:
        target = call("Target.createTarget", {"url": "about:blank"})["targetId"]
        s = call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            call(f"{domain}.enable", session=s)
        call("Page.navigate", {"url": html_path.resolve().as_uri()}, session=s)
        while not any(e.get("method") == "Page.loadEventFired" for e in events):
            events.append(recv())
        js = ("JSON.stringify([...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight, "
              "i.getBoundingClientRect().width]))")
        images = json.loads(call("Runtime.evaluate", {"expression": js, "returnByValue": True}, session=s)["result"]["value"])
        if screenshot is not None:
            shot = call("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True}, session=s)
            import base64

            screenshot.write_bytes(base64.b64decode(shot["data"]))
        try:
            call("Browser.close")
        except (EOFError, RuntimeError):
            pass
    finally:
        os.close(w_in)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        os.close(r_out)
    logs = [e["params"]["entry"] for e in events if e.get("method") == "Log.entryAdded"]
    console = [e["params"] for e in events if e.get("method") == "Runtime.consoleAPICalled"]
    exceptions = [e["params"] for e in events if e.get("method") == "Runtime.exceptionThrown"]
    return {"images": images, "logs": logs, "console": console, "exceptions": exceptions,
            "stderr_console": [ln for ln in err.splitlines() if "CONSOLE" in ln]}


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install -y --no-install-recommends chromium)")
def test_page_renders_in_chromium(dataset, episodes, tmp_path):
    out = write_report(dataset, tmp_path / "report.html", episodes=[episodes])
    n_img = out.read_text().count("<img ")
    got = _cdp_page(out, tmp_path / "profile", screenshot=tmp_path / "report.png")
    assert not got["exceptions"] and not got["console"] and not got["stderr_console"], got
    assert not [e for e in got["logs"] if e.get("level") in ("error", "warning")], got["logs"]
    assert len(got["images"]) == n_img > 20
    broken = [i for i, (complete, w, h, shown) in enumerate(got["images"]) if not (complete and w > 0 and h > 0 and shown > 0)]
    assert not broken, f"images {broken} did not render"
    assert (tmp_path / "report.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium")
def test_chromium_check_catches_a_broken_page(tmp_path):
    """The check itself: a broken image and a blocked external resource are caught."""
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"><meta http-equiv="Content-Security-Policy" '
                    "content=\"default-src 'none'; img-src data:\"></head><body>"
                    '<img src="data:image/png;base64,AAAA"><img src="https://example.invalid/x.png"></body></html>')
    got = _cdp_page(page, tmp_path / "profile")
    assert [w for _, w, _, _ in got["images"]] == [0, 0]
    assert any(e.get("level") == "error" for e in got["logs"])
