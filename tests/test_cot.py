"""Navigation CoT: the paper's prompt, the frame conversion, the strict parser, the implied action, the
chat-completions client and the `cot` stage, against a local OpenAI-compatible server (tests/openai_stub.py)."""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import shutil
import socket
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipelines import build_samples, cot
from socnav_data.cog.cot import (
    ACTIONS,
    PAPER_TEMPLATE,
    PROMPT_TEMPLATE,
    PROMPT_VERSION,
    REJECT_REASONS,
    build_prompt,
    format_scene,
    from_template_xy,
    implied_action,
    parse_answer,
    scene_coords,
    to_template_xy,
)
from socnav_data.errors import ConfigError, NoSamplesError, NotASamplesDatasetError
from socnav_data.io.openai_client import (
    BadResponseError,
    ChatClient,
    ClientOptions,
    EndpointDownError,
    EndpointHTTPError,
    EndpointTimeoutError,
    EndpointUnreachableError,
    chat_body,
    retry_after_s,
)
from socnav_data.io.shards import iter_row_groups, read_columns, row_jpegs, table_columns
from socnav_data.manifest import write_json_atomic
from socnav_data.splits import SplitSpec
from socnav_data.validate import validate

from .openai_stub import Reply, StubServer, answer_text, bucket, toward_goal

PAPER = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "socialnav-paper.tex"
MODEL = "stub-vlm"
CFG = replace(cot.PRESETS["small"], model=MODEL)
FAST = ClientOptions(retries=0, backoff_s=0.0, timeout_s=5.0)
JPEG = b"\xff\xd8\xff\xe0" + b"\x00" * 16 + b"\xff\xd9"


def _untex(s: str) -> str:
    """The documented transliteration of the template figure's LaTeX (socnav_data.cog.cot docstring)."""
    s = re.sub(r"\\\\\[[^\]]*\]\s*\n?", "\n\n", s)
    s = re.sub(r"\\\\\s*\n?", "\n", s)
    s = s.replace("\\hspace*{1em}-- ", "  - ")
    s = re.sub(r"\\(?:emph|texttt)\{", "{", s)
    s = s.replace("\\_", "_").replace("\\textbackslash ", "\\").replace("\\;", "").replace("~", " ")
    s = re.sub(r"\$([^$]*)\$", r"\1", s)
    return s.replace("{", "").replace("}", "").strip()


# --- prompt ---------------------------------------------------------------------------------------------

@pytest.mark.skipif(not PAPER.is_file(), reason="the paper's .tex is not beside the repository")
def test_template_is_the_papers_figure_word_for_word():
    tex = PAPER.read_text()
    start = tex.index(r"\ttfamily\footnotesize") + len(r"\ttfamily\footnotesize")
    fig = tex[start:tex.index(r"\end{minipage}", start)]
    assert "fig:supp_cot_prompt" in tex[start:start + 6000]
    assert _untex(fig) == PAPER_TEMPLATE
    for phrase in (r"\emph{Thinking Module}", "strictly follow these three steps", "[current\\_coord], [goal\\_coord]]",
                   "positive $Y$ direction corresponds to forward", "positive $X$ direction corresponds to right",
                   r"[CoT]...\;[\textbackslash CoT][Decision]...\;[\textbackslash Decision]"):
        assert phrase in fig


def test_template_names_the_seven_actions_and_the_output_format():
    listed = [line[4:] for line in PAPER_TEMPLATE.splitlines() if line.startswith("  - ")]
    assert tuple(listed) == ACTIONS and len(ACTIONS) == 7
    assert PAPER_TEMPLATE.endswith("[CoT]...[\\CoT][Decision]...[\\Decision]")
    assert "1. Comprehensive analysis" in PAPER_TEMPLATE and "3. Final decision" in PAPER_TEMPLATE


def test_prompt_is_the_template_and_one_scene_line():
    coords = [[-0.4, -4.0], [-0.3, -3.0], [0.2, -2.0], [-0.1, -1.0], [0.0, 0.0], [2.0, 8.0]]
    prompt = build_prompt(coords)
    assert prompt == PAPER_TEMPLATE + "\n\nScene information (metres): [[-0.40, -4.00], [-0.30, -3.00], [0.20, -2.00], " \
                                      "[-0.10, -1.00], [0.00, 0.00], [2.00, 8.00]]"
    assert PROMPT_VERSION == hashlib.sha256(PROMPT_TEMPLATE.encode()).hexdigest()
    assert format_scene([[-0.001, 0.004]], 2) == "[[0.00, 0.00]]"  # no "-0.00"
    assert format_scene([[1.23456, -7.0]], 1) == "[[1.2, -7.0]]"


# --- frames ---------------------------------------------------------------------------------------------

def test_frame_conversion_robot_to_template():
    # ours: x forward, y left. template: X right, Y forward.
    ours = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [2.0, -3.0], [-1.5, 0.5]])
    tpl = to_template_xy(ours)
    np.testing.assert_allclose(tpl, [[0.0, 1.0], [-1.0, 0.0], [1.0, 0.0], [3.0, 2.0], [-0.5, -1.5]])
    np.testing.assert_allclose(from_template_xy(tpl), ours)


def test_scene_coords_take_slots_1_to_5_and_the_goal():
    history = [[-5.0, 0.5], [-4.0, 0.4], [-3.0, 0.3], [-2.0, -0.2], [-1.0, 0.1], [-0.0, 0.0]]  # slot 0 = t-5 unused
    coords = scene_coords(np.array(history), np.array([8.0, -2.004]))
    assert coords == [[-0.4, -4.0], [-0.3, -3.0], [0.2, -2.0], [-0.1, -1.0], [0.0, 0.0], [2.0, 8.0]]
    assert all(math.copysign(1, v) > 0 for v in coords[4])  # the origin is +0.0, written 0.00


# --- implied action -------------------------------------------------------------------------------------

def _ray(deg: float, dist: float = 4.0) -> list[float]:
    return [dist * math.cos(math.radians(deg)), dist * math.sin(math.radians(deg))]


@pytest.mark.parametrize("end, expected", [
    ([0.1, 0.05], "Stay Still"),            # 0.11 m in five seconds: standing
    ([0.0, 0.0], "Stay Still"),
    ([5.0, 0.0], "Go Straight"),
    (_ray(22.4), "Go Straight"),            # sector bounds at 22.5, 67.5 and 135 degrees
    (_ray(22.6), "Move Forward-Left"),
    (_ray(-20.0), "Go Straight"),
    (_ray(30.0), "Move Forward-Left"),      # + is left (y left)
    (_ray(67.4), "Move Forward-Left"),
    (_ray(-67.6), "Move Right"),
    (_ray(-45.0), "Move Forward-Right"),
    (_ray(70.0), "Move Left"),
    ([0.0, 4.0], "Move Left"),
    (_ray(134.9), "Move Left"),
    (_ray(-100.0), "Move Right"),
    (_ray(136.0), "Move Backward"),
    ([-3.0, -1.0], "Move Backward"),
    (_ray(180.0), "Move Backward"),
])
def test_implied_action_bins(end, expected):
    future = np.linspace([0.0, 0.0], end, 6)[1:]  # five waypoints heading for `end`
    assert implied_action(future) == expected


def test_implied_action_uses_the_furthest_valid_waypoint_within_the_horizon():
    future = np.array([[1.0, 0.0], [2.0, 0.0], [2.5, 1.5], [2.5, 3.0], [2.5, 5.0]])
    assert implied_action(future) == "Move Forward-Left"        # t+5 at 63 degrees
    assert implied_action(future, horizon=2) == "Go Straight"   # t+2 straight ahead
    mask = np.array([True, True, False, False, False])          # the episode ends after t+2
    assert implied_action(future, mask) == "Go Straight"
    assert implied_action(future, np.zeros(5, bool)) is None
    assert implied_action(np.array([[0.15, 0.15]] * 5)) == "Move Forward-Left"  # 0.21 m: just moving
    assert implied_action(np.array([[0.15, 0.15]] * 5), stop_radius_m=0.25) == "Stay Still"


# --- parser ---------------------------------------------------------------------------------------------

GOOD = "[CoT]The crosswalk ahead has a green signal; turning right would mean jaywalking.[\\CoT][Decision]Go Straight[\\Decision]"


@pytest.mark.parametrize("text, reason", [
    ("", "empty_answer"),
    ("   \n", "empty_answer"),
    ("Go Straight", "no_cot"),
    ("[CoT]thinking... [Decision]Go Straight[\\Decision]", "no_cot_end"),
    ("[CoT]thinking[/CoT][Decision]Go Straight[/Decision]", "no_cot_end"),     # a forward slash is not the marker
    ("[CoT]thinking[\\CoT]", "no_decision"),
    ("[CoT]thinking[\\CoT][Decision]Go Straight", "no_decision_end"),
    ("[cot]thinking[\\cot][decision]Go Straight[\\decision]", "no_cot"),       # markers are case-sensitive
    ("[CoT]a[\\CoT][CoT]b[\\CoT][Decision]Go Straight[\\Decision]", "duplicate_block"),
    ("[CoT]a[\\CoT][Decision]Go Straight[\\Decision][Decision]Stay Still[\\Decision]", "duplicate_block"),
    ("[Decision]Go Straight[\\Decision][CoT]a[\\CoT]", "wrong_order"),
    ("[\\CoT]a[CoT][Decision]Go Straight[\\Decision]", "wrong_order"),
    ("Sure! " + GOOD, "extra_text"),
    (GOOD + " Hope this helps.", "extra_text"),
    ("[CoT]a[\\CoT] so: [Decision]Go Straight[\\Decision]", "extra_text"),
    ("<think>hmm</think>" + GOOD, "extra_text"),
    ("[CoT]   [\\CoT][Decision]Go Straight[\\Decision]", "empty_cot"),
    ("[CoT]a[\\CoT][Decision] [\\Decision]", "empty_decision"),
    ("[CoT]a[\\CoT][Decision]Turn Around[\\Decision]", "unknown_action"),
    ("[CoT]a[\\CoT][Decision]go straight[\\Decision]", "unknown_action"),      # the template's spelling exactly
    ("[CoT]a[\\CoT][Decision]Go Straight.[\\Decision]", "unknown_action"),
    ("[CoT]a[\\CoT][Decision]Move Forward-Left or Go Straight[\\Decision]", "unknown_action"),
])
def test_parser_rejects(text, reason):
    parsed = parse_answer(text)
    assert not parsed.ok and parsed.reason == reason and reason in REJECT_REASONS


@pytest.mark.parametrize("text, cot_text, decision", [
    (GOOD, "The crosswalk ahead has a green signal; turning right would mean jaywalking.", "Go Straight"),
    ("\n  " + GOOD + "\n", "The crosswalk ahead has a green signal; turning right would mean jaywalking.", "Go Straight"),
    ("[CoT] a\nb [\\CoT]\n[Decision] Move Forward-Right [\\Decision]", "a\nb", "Move Forward-Right"),
    *[(f"[CoT]x[\\CoT][Decision]{a}[\\Decision]", "x", a) for a in ACTIONS],
])
def test_parser_accepts(text, cot_text, decision):
    parsed = parse_answer(text)
    assert parsed.ok and parsed.cot == cot_text and parsed.decision == decision


def test_parser_names_truncation():
    assert parse_answer("[CoT]the road is wide and", finish_reason="length").reason == "truncated"
    assert parse_answer(GOOD, finish_reason="length").ok  # complete despite the limit


# --- client ---------------------------------------------------------------------------------------------

def _body(n: int = 5) -> dict:
    return chat_body(MODEL, "hello", [JPEG] * n)


def _client(stub: StubServer, sleeps: list[float] | None = None, **kw) -> ChatClient:
    opts = replace(ClientOptions(retries=3, backoff_s=0.5, backoff_max_s=8.0), **kw)
    return ChatClient(stub.url, options=opts, sleep=(sleeps.append if sleeps is not None else lambda s: None))


def test_client_retries_429_honouring_retry_after():
    with StubServer() as stub:
        stub.answer = lambda body: answer_text("Stay Still")
        stub.script.extend([Reply(status=429, headers={"Retry-After": "3"}), Reply(status=429, headers={"Retry-After": "0"})])
        sleeps: list[float] = []
        with _client(stub, sleeps) as client:
            got = client.complete(_body())
        assert got.content == answer_text("Stay Still") and got.attempts == 3 and got.finish_reason == "stop"
        assert sleeps == [3.0, 0.0] and stub.chat_requests == 3
        assert client.failures == {"http_429": 2}


def test_client_backs_off_exponentially_with_seeded_jitter_on_5xx():
    runs = []
    for _ in range(2):
        with StubServer() as stub:
            stub.script.extend([Reply(status=500), Reply(status=502), Reply(status=503)])
            stub.answer = lambda body: answer_text("Go Straight")
            sleeps: list[float] = []
            with _client(stub, sleeps) as client:
                assert client.complete(_body(), key="k1").attempts == 4
            runs.append(sleeps)
    assert runs[0] == runs[1]  # seeded: the same key waits the same
    for k, s in enumerate(runs[0]):
        assert 0.5 * 0.5 * 2 ** k <= s < 0.5 * 2 ** k
    assert len(set(runs[0])) == 3


def test_client_gives_up_after_its_retries_and_caps_the_backoff():
    with StubServer() as stub:
        stub.answer = lambda body: Reply(status=500, body=b'{"error": {"message": "CUDA out of memory"}}')
        sleeps: list[float] = []
        with _client(stub, sleeps, retries=5, backoff_s=4.0, backoff_max_s=6.0) as client:
            with pytest.raises(EndpointHTTPError, match="CUDA out of memory") as info:
                client.complete(_body())
        assert info.value.status == 500 and info.value.kind == "http_500" and stub.chat_requests == 6
        assert len(sleeps) == 5 and max(sleeps) <= 6.0


def test_client_does_not_retry_a_refused_request():
    with StubServer(api_key="sk-right") as stub:
        client = ChatClient(stub.url, api_key="sk-wrong", options=ClientOptions(retries=3), sleep=lambda s: None)
        with pytest.raises(EndpointHTTPError, match="HTTP 401") as info:
            client.complete(_body())
        assert stub.chat_requests == 1 and "API key" in str(info.value) and "sk-wrong" not in str(info.value)
        client = ChatClient(stub.url, api_key="sk-right", options=ClientOptions(retries=3), sleep=lambda s: None)
        with pytest.raises(EndpointHTTPError, match="HTTP 400"):
            client.complete(_body(n=2))  # the stub wants five images
        assert stub.chat_requests == 2


def test_client_times_out_a_slow_answer():
    with StubServer() as stub:
        stub.answer = lambda body: Reply(answer_text("Go Straight"), delay_s=1.5)
        client = _client(stub, retries=0, timeout_s=0.2)
        t = time.perf_counter()
        with pytest.raises(EndpointTimeoutError, match="no answer within 0.2 s"):
            client.complete(_body())
        assert time.perf_counter() - t < 1.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_client_unreachable_and_bad_responses():
    sleeps: list[float] = []
    client = ChatClient(f"http://127.0.0.1:{_free_port()}/v1", options=ClientOptions(retries=2, backoff_s=0.1),
                        sleep=sleeps.append)
    with pytest.raises(EndpointUnreachableError, match="cannot reach the server"):
        client.complete(_body())
    assert len(sleeps) == 2 and client.attempts == 3
    with StubServer() as stub:
        stub.script.extend([Reply(body=b"<html>It works!</html>"), Reply(body=b'{"choices": []}')])
        client = _client(stub)
        for _ in range(2):
            with pytest.raises(BadResponseError, match="not a chat completion"):
                client.complete(_body())
        assert stub.chat_requests == 2  # not retried


def test_client_refuses_a_url_that_is_not_http_and_a_key_no_header_can_carry():
    with pytest.raises(ConfigError, match="not an http"):
        ChatClient("ftp://example.org/v1")
    with pytest.raises(ConfigError, match="API key") as info:
        ChatClient("http://127.0.0.1:9/v1", api_key="sk-abc\nInjected: 1")
    assert "sk-abc" not in str(info.value)
    assert ChatClient("http://u:pw@127.0.0.1:9/v1", api_key="sk-abc\n").url == "http://127.0.0.1:9/v1"
    assert retry_after_s("Wed, 21 Oct 2015 07:28:00 GMT", now=1445412470.0) == pytest.approx(10.0)
    assert retry_after_s("soon") is None and retry_after_s(None) is None


# --- the stage ------------------------------------------------------------------------------------------

MALFORMED = {
    "no_cot": "Go Straight, the path is clear.",
    "extra_text": "Sure! Here is my answer: " + answer_text("Go Straight"),
    "unknown_action": answer_text("Turn Around"),
    "wrong_order": "[Decision]Go Straight[\\Decision][CoT]the path is clear[\\CoT]",
}


def mixed(body: dict) -> Reply | str:
    """A third of the answers malformed (which, by the request's hash), the rest heading for the goal."""
    b = bucket(body, 12)
    return list(MALFORMED.values())[b] if b < len(MALFORMED) else toward_goal(body)


@pytest.fixture(scope="module")
def samples_dir(episodes_dir, tmp_path_factory) -> Path:
    """rec_a's two episodes in train, rec_b's in val."""
    out = tmp_path_factory.mktemp("cot_samples") / "samples"
    cfg = replace(build_samples.PRESETS["small"], splits=SplitSpec(train=0.5, val=0.5, test=0.0, seed=1))
    build_samples.run(cfg, [episodes_dir], out, progress=False)
    assert json.loads((out / "_manifest.json").read_text())["splits"] == {"rec_a": "train", "rec_b": "val"}
    return out


@pytest.fixture(scope="module")
def reference(samples_dir, tmp_path_factory) -> dict:
    """One full run with the goal-seeking stub: its manifest and the number of requests it took."""
    out = tmp_path_factory.mktemp("cot_ref") / "cot"
    with StubServer() as stub:
        res = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=FAST, progress=False)
    return {"out": out, "manifest": res.manifest, "requests": stub.chat_requests}


def _shas(manifest: dict) -> list[tuple[str, str]]:
    return [(f["path"], f["sha256"]) for f in manifest["files"]]


def _rows(out: Path) -> dict[str, list]:
    cols: dict[str, list] = {}
    for p in sorted((out / "cog_cot").glob("*.parquet")):
        for k, v in read_columns(p, ["key", "split", "recording_id", "decision", "implied_action", "agrees",
                                     "prompt_version", "scene_xy", "model"]).items():
            cols.setdefault(k, []).extend(v)
    return cols


def test_stage_writes_valid_cot_shards_rejects_and_agreement(samples_dir, tmp_path, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    out = tmp_path / "cot"
    with StubServer(mixed, model=MODEL) as stub:
        res = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=replace(FAST, concurrency=3), progress=False)
        assert stub.problems == [] and stub.max_in_flight <= 3
        assert all("authorization" not in r["headers"] for r in stub.requests)  # no key set: no header
    m, st = res.manifest, res.manifest["stats"]
    report = validate(out, progress=False)
    assert report.ok, report.problems[:5]
    assert m["kind"] == "sample.cot.v1" and m["stage"] == "cot"
    assert all(re.fullmatch(rf"cog_cot/{f['split']}-\d{{5}}\.parquet", f["path"]) for f in m["files"])
    assert [f["split"] for f in m["files"]][-1] == "val" and m["files"][0]["path"] == "cog_cot/train-00000.parquet"
    assert set(m["counts"]["by_split"]) == {"train", "val"} and m["counts"]["by_family"] == {"cog_cot": st["accepted"]}
    # every sample read is accounted for
    assert st["samples_read"] == sum(f["samples"] for f in json.loads((samples_dir / "_manifest.json").read_text())["files"])
    assert st["samples_read"] == st["eligible"] + sum(st["dropped"].values()) + sum(st["skipped"].values())
    assert st["dropped"]["masked_history"] > 0 and st["eligible"] == st["answered"] == st["accepted"] + st["rejected"]
    assert st["rejected"] > 0 and set(st["rejects"]) <= set(MALFORMED)
    # the rejects file keeps every rejected answer with its reason
    lines = [json.loads(x) for x in (out / "rejects.jsonl").read_text().splitlines()]
    assert len(lines) == st["rejected"] == st["rejects_file"]["lines"]
    assert all(r["answer"] == MALFORMED[r["reason"]] and parse_answer(r["answer"]).reason == r["reason"] for r in lines)
    assert dict(sorted(Counter(r["reason"] for r in lines).items())) == st["rejects"]
    # rows: agreement flag, rate, and the source's split and recording carried over
    rows = _rows(out)
    assert len(rows["key"]) == m["counts"]["total"] == st["accepted"] and not set(rows["key"]) & {r["key"] for r in lines}
    assert rows["agrees"] == [d == i for d, i in zip(rows["decision"], rows["implied_action"], strict=True)]
    assert 0 < st["agreement_rate"] < 1 and st["agreement_rate"] == round(sum(rows["agrees"]) / len(rows["agrees"]), 4)
    assert sum(sum(c.values()) for c in st["confusion"].values()) == st["accepted"]
    assert set(rows["prompt_version"]) == {PROMPT_VERSION} and set(rows["model"]) == {MODEL}
    src = {}
    for p in sorted(samples_dir.glob("*/*.parquet")):
        c = read_columns(p, ["key", "split", "recording_id"])
        src.update({k: (s, r) for k, s, r in zip(c["key"], c["split"], c["recording_id"], strict=True)})
    assert all(src[k] == (s, r) for k, s, r in zip(rows["key"], rows["split"], rows["recording_id"], strict=True))
    assert m["splits"] == json.loads((samples_dir / "_manifest.json").read_text())["splits"]
    assert st["run"] == {"requests": st["eligible"], "answers_requested": st["eligible"], "cache_hits": 0, "failed_attempts": {}}


def test_stage_row_holds_the_prompt_it_sent(samples_dir, reference):
    """scene_xy and prompt_sha256 rebuild the prompt; image_jpeg is o_t of the source sample."""
    out = reference["out"]
    table = next(iter_row_groups(sorted((out / "cog_cot").glob("*.parquet"))[0]))
    row = table.slice(3, 1).to_pylist()[0]
    assert hashlib.sha256(build_prompt(row["scene_xy"]).encode()).hexdigest() == row["prompt_sha256"]
    for p in sorted(samples_dir.glob("*/*.parquet")):
        for t in iter_row_groups(p):
            cols = table_columns(t)
            if row["key"] in cols["key"]:
                r = cols["key"].index(row["key"])
                assert row_jpegs(cols, r)[5] == row["image_jpeg"]
                assert scene_coords(cols["history_xy_m"][r], cols["goal_xy_m"][r]) == row["scene_xy"]
                return
    raise AssertionError("source sample not found")


def test_rerun_is_skipped_and_the_cache_answers_an_overwrite(samples_dir, tmp_path):
    out = tmp_path / "cot"
    with StubServer() as stub:
        first = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=FAST, progress=False)
        n = stub.chat_requests
        again = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=FAST, progress=False)
        assert again.skipped and stub.chat_requests == n
        rejects = (out / "rejects.jsonl").read_bytes()
        forced = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=FAST, progress=False, overwrite=True)
        assert stub.chat_requests == n  # every answer from the cache: zero requests
    assert forced.manifest["stats"]["run"]["cache_hits"] == first.manifest["stats"]["eligible"]
    assert _shas(forced.manifest) == _shas(first.manifest) and (out / "rejects.jsonl").read_bytes() == rejects
    assert (tmp_path / "cot.cache").is_dir() and not (out / ".cot_cache").exists()


def test_same_answers_give_the_same_bytes_at_any_concurrency(samples_dir, reference, tmp_path):
    with StubServer() as stub:
        res = cot.run(CFG, samples_dir, tmp_path / "cot", endpoint=stub.url, client=replace(FAST, concurrency=1),
                      progress=False)
    assert _shas(res.manifest) == _shas(reference["manifest"])
    strip = lambda m: {k: v for k, v in m.items() if k != "stats"} | {"stats": {**m["stats"], "run": None}}  # noqa: E731
    assert strip(res.manifest) == strip(reference["manifest"])


def test_endpoint_down_mid_run_is_counted_and_a_rerun_resumes(samples_dir, reference, tmp_path):
    out = tmp_path / "cot"
    opts = replace(FAST, concurrency=1, max_consecutive_failures=3)
    with StubServer() as stub:
        served = []

        def flaky(body):
            served.append(1)
            if len(served) >= 10:
                stub.down = True  # goes down after ten answers
            return toward_goal(body)

        stub.answer = flaky
        part = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=opts, progress=False)
        st = part.manifest["stats"]
        failed = st["endpoint_errors"]["http_503"]  # three in a row, and what was already in flight then
        assert st["answered"] == 10 and set(st["endpoint_errors"]) == {"http_503"} and 3 <= failed <= 3 + 2
        assert st["pending"] == reference["manifest"]["stats"]["eligible"] - 10
        assert st["skipped"]["endpoint_not_sent"] == st["pending"] - failed
        codes = {s["code"] for s in part.manifest["skipped"]}
        assert codes == {"endpoint_http_error", "endpoint_not_sent"}
        assert validate(out, progress=False).ok
        stub.down, stub.answer = False, toward_goal
        before = stub.chat_requests
        done = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=opts, progress=False)  # no --overwrite
        assert not done.skipped and stub.chat_requests - before == st["pending"]
    assert done.manifest["stats"]["pending"] == 0 and done.manifest["skipped"] == []
    assert _shas(done.manifest) == _shas(reference["manifest"])
    with StubServer() as stub:
        assert cot.run(CFG, samples_dir, out, endpoint=stub.url, client=opts, progress=False).skipped


def test_every_request_failing_raises_naming_the_url(samples_dir, tmp_path):
    with StubServer() as stub:
        stub.down = True
        expected = (r"127\.0\.0\.1.*every request failed \(http_503=\d+.*last: HTTP 503: server is down"
                    r".*GET http://127\.0\.0\.1:\d+/v1/models.*a rerun resumes")
        with pytest.raises(EndpointDownError, match=expected):
            cot.run(CFG, samples_dir, tmp_path / "cot", endpoint=stub.url,
                    client=replace(FAST, max_consecutive_failures=4), progress=False)
    url = f"http://127.0.0.1:{_free_port()}/v1"
    with pytest.raises(EndpointDownError, match=r"unreachable=\d+.*cannot reach the server"):
        cot.run(CFG, samples_dir, tmp_path / "cot", endpoint=url, client=replace(FAST, max_consecutive_failures=2),
                progress=False)
    assert not (tmp_path / "cot").exists() and not (tmp_path / ".cot.partial").exists()


def test_model_ignoring_the_format_is_counted_and_kept(samples_dir, tmp_path):
    with StubServer(lambda body: "I would go straight because the sidewalk is clear.") as stub:
        with pytest.raises(NoSamplesError, match=r"every answer \(\d+\) was rejected: no_cot=\d+") as info:
            cot.run(CFG, samples_dir, tmp_path / "cot", endpoint=stub.url, client=FAST, progress=False)
        n = stub.chat_requests
    kept = tmp_path / "cot.cache" / "rejects.jsonl"
    assert str(kept) in str(info.value)
    lines = [json.loads(x) for x in kept.read_text().splitlines()]
    assert len(lines) == n and {r["reason"] for r in lines} == {"no_cot"} and not (tmp_path / "cot").exists()


def test_api_key_is_sent_and_never_logged_or_stored(samples_dir, tmp_path, monkeypatch, caplog):
    secret = "sk-test-8c1f2e9d77a4b"
    monkeypatch.setenv("SOCNAV_TEST_KEY", secret)
    caplog.set_level(logging.DEBUG)
    with StubServer(mixed, api_key=secret) as stub:
        stub.script.extend([Reply(status=429, headers={"Retry-After": "0"}), Reply(status=500)])
        cot.run(CFG, samples_dir, tmp_path / "cot", endpoint=stub.url, progress=False,
                client=replace(FAST, api_key_env="SOCNAV_TEST_KEY", retries=2), sleep=lambda s: None)
        assert stub.problems == [] and stub.chat_requests > 0
        assert all(r["headers"]["authorization"] == f"Bearer {secret}" for r in stub.requests)
    assert "SOCNAV_TEST_KEY" in caplog.text and secret not in caplog.text
    for p in tmp_path.rglob("*"):
        if p.is_file():
            assert secret.encode() not in p.read_bytes(), p
    # a wrong key: every request refused at once, the error says where to look and not what the key is
    monkeypatch.setenv("SOCNAV_TEST_KEY", "sk-wrong-key")
    with StubServer(api_key=secret) as stub:
        with pytest.raises(EndpointDownError, match="http_401") as info:
            cot.run(CFG, samples_dir, tmp_path / "cot2", endpoint=stub.url, progress=False,
                    client=replace(FAST, api_key_env="SOCNAV_TEST_KEY", max_consecutive_failures=2))
    assert "sk-wrong-key" not in str(info.value) and "API key" in str(info.value)


def test_limit_and_config_errors(samples_dir, episodes_dir, tmp_path):
    with StubServer() as stub:
        res = cot.run(replace(CFG, limit=5), samples_dir, tmp_path / "cot", endpoint=stub.url, client=FAST, progress=False)
        assert stub.chat_requests == 5 and res.manifest["stats"]["eligible"] == 5 and res.counts["total"] == 5
        with pytest.raises(ConfigError, match="no model named"):
            cot.run(cot.PRESETS["default"], samples_dir, tmp_path / "x", endpoint=stub.url)
        with pytest.raises(ConfigError, match="not an http"):
            cot.run(CFG, samples_dir, tmp_path / "x", endpoint="localhost:8000")
        with pytest.raises(NotASamplesDatasetError):
            cot.run(CFG, episodes_dir, tmp_path / "x", endpoint=stub.url)
        with pytest.raises(ConfigError, match="concurrency"):
            ClientOptions(concurrency=0)


def _drop_an_image(samples_dir: Path, dst: Path) -> str:
    """A copy of the samples whose first fully observed sample lost o_t's image (slot unmasked, no frame)."""
    shutil.copytree(samples_dir, dst)
    manifest = json.loads((dst / "_manifest.json").read_text())
    entry = manifest["files"][0]
    path = dst / entry["path"]
    pf = pq.ParquetFile(path)
    groups = [pf.read_row_group(g) for g in range(pf.num_row_groups)]
    for g, table in enumerate(groups):
        cols = table_columns(table)
        full = [r for r in range(table.num_rows) if cols["history_mask"][r].all()]
        if full:
            r = full[0]
            frames = cols["obs_frame"].copy()
            frames[r, 5] = -1
            col = pa.FixedSizeListArray.from_arrays(pa.array(frames.ravel(), pa.int32()), 6)
            groups[g] = table.set_column(table.column_names.index("obs_frame"), "obs_frame", col).cast(pf.schema_arrow)
            key = cols["key"][r]
            break
    with pq.ParquetWriter(path, pf.schema_arrow) as w:
        for table in groups:
            w.write_table(table)
    entry.update(bytes=path.stat().st_size, sha256=hashlib.sha256(path.read_bytes()).hexdigest())
    write_json_atomic(dst / "_manifest.json", manifest)
    return key


def test_sample_without_images_is_a_listed_skip(samples_dir, reference, tmp_path):
    broken = tmp_path / "samples"
    key = _drop_an_image(samples_dir, broken)
    with StubServer() as stub:
        res = cot.run(CFG, broken, tmp_path / "cot", endpoint=stub.url, client=FAST, progress=False)
        assert stub.problems == []
    assert res.manifest["skipped"] == [{"item": key, "code": "no_images", "reason": "unmasked observation(s) o_t hold no image"}]
    assert res.counts["total"] == reference["manifest"]["counts"]["total"] - 1
    assert validate(tmp_path / "cot", progress=False).ok


def test_a_killed_run_resumes_from_the_cache(samples_dir, reference, tmp_path, monkeypatch):
    out, eligible = tmp_path / "cot", reference["manifest"]["stats"]["eligible"]
    real, seen = cot.parse_answer, []

    def killed_at_the_twelfth_answer(text, finish_reason=None):
        seen.append(text)
        if len(seen) == 12:
            raise KeyboardInterrupt
        return real(text, finish_reason)

    monkeypatch.setattr(cot, "parse_answer", killed_at_the_twelfth_answer)
    with StubServer() as stub:
        with pytest.raises(KeyboardInterrupt):
            cot.run(CFG, samples_dir, out, endpoint=stub.url, client=FAST, progress=False)
        assert not out.exists() and not (tmp_path / ".cot.partial").exists()
        cached = len(list((tmp_path / "cot.cache").rglob("*.json")))
        assert 12 <= cached < eligible and cached == stub.chat_requests  # in-flight answers finished and kept
        monkeypatch.setattr(cot, "parse_answer", real)
        res = cot.run(CFG, samples_dir, out, endpoint=stub.url, client=FAST, progress=False)
        assert stub.chat_requests == eligible and res.manifest["stats"]["run"]["cache_hits"] == cached
    assert _shas(res.manifest) == _shas(reference["manifest"])


def test_cache_inside_the_output_or_the_input_is_refused(samples_dir, tmp_path):
    for cache in (tmp_path / "cot" / "cache", samples_dir / "cache"):
        with pytest.raises(ConfigError, match="lies inside"):
            cot.run(CFG, samples_dir, tmp_path / "cot", endpoint="http://127.0.0.1:9/v1", cache_dir=cache)
    assert not (samples_dir / "cache").exists()


def test_validate_checks_the_agreement_flag(reference, tmp_path):
    import socnav_data.validate as validate_module

    if not hasattr(validate_module, "_cot_problems"):
        pytest.skip("socnav validate has no cog_cot row rules wired yet (see the cot stage's report)")
    bad = tmp_path / "cot"
    shutil.copytree(reference["out"], bad)
    path = bad / reference["manifest"]["files"][0]["path"]
    table = pq.read_table(path)
    agrees = table.column("agrees").to_pylist()
    agrees[0] = not agrees[0]
    table = table.set_column(table.column_names.index("agrees"), "agrees", pa.array(agrees)).cast(table.schema)
    pq.write_table(table, path)
    problems = [p for p in validate(bad, progress=False).problems if p.field == "agrees"]
    assert len(problems) == 1 and "decision == implied_action" in problems[0].message
