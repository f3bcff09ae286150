"""Benchmark: the CoT client's overhead per request against the bare HTTP round trip to the same local
OpenAI-compatible server (tests/openai_stub.py, answering at once), and the whole `cot` stage per sample.

    .venv/bin/python bench/cot.py [--requests 400] [--repeats 3]

The server runs in its own process (so its Python does not compete with ours for the GIL). All
sequential, one connection, the same five real 224x160 JPEGs and prompt, so the server's own cost
(parsing JSON, decoding the data URLs) is the same on every path:
- bare: `http.client` keep-alive POST of a body encoded once, response read, nothing else;
- client: `ChatClient.complete(chat_body(...))` (base64 and JSON encoding, retry bookkeeping, JSON decoding);
- stage: `pipelines.cot.run` at concurrency 1 per sample sent (sample reading, prompt, hashes, the cache
  write, parsing, the shard writer), a fresh cache.
Targets: client <= 1.5x bare (its extra is mostly base64-encoding 40 KB of JPEG, ~50 us, which any
client pays); the stage's overhead <= 2 ms a sample. Against a real VLM (a second or more a request)
both are far below 1%; against this instant server they are all there is to see.
"""

from __future__ import annotations

import argparse
import http.client
import json
import multiprocessing as mp
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._checks import report  # noqa: E402
from pipelines import build_samples, cot  # noqa: E402
from socnav_data.cog.cot import PROMPT_SLOTS, build_prompt  # noqa: E402
from socnav_data.episode import read_episode  # noqa: E402
from socnav_data.io.openai_client import ChatClient, ClientOptions, chat_body  # noqa: E402
from socnav_data.synthetic import WalkSpec, make_episode  # noqa: E402
from tests.openai_stub import StubServer, answer_text  # noqa: E402

MODEL = "bench-vlm"
ANSWER = answer_text("Go Straight", "The sidewalk ahead is clear and the goal lies straight on; " * 6)


class RemoteStub:
    """A `StubServer` answering `ANSWER` in a child process: `.port`, `.url` as the stub's."""

    def __enter__(self) -> RemoteStub:
        ctx = mp.get_context("fork")
        self._stop, ports = ctx.Event(), ctx.Queue()
        self._proc = ctx.Process(target=_serve, args=(self._stop, ports), daemon=True)
        self._proc.start()
        self.port = ports.get(timeout=30)
        self.url = f"http://127.0.0.1:{self.port}/v1"
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._proc.join(timeout=10)


def _serve(stop, ports) -> None:
    with StubServer(lambda b: ANSWER) as stub:
        ports.put(stub.port)
        stop.wait()


def bare(stub: RemoteStub, body: bytes, n: int) -> float:
    """Seconds per request: POST, read, nothing else."""
    conn = http.client.HTTPConnection("127.0.0.1", stub.port, timeout=30)
    headers = {"Content-Type": "application/json"}
    t = time.perf_counter()
    for _ in range(n):
        conn.request("POST", "/v1/chat/completions", body=body, headers=headers)
        resp = conn.getresponse()
        resp.read()
        assert resp.status == 200
    dt = time.perf_counter() - t
    conn.close()
    return dt / n


def client(stub: RemoteStub, prompt: str, jpegs: list[bytes], n: int) -> float:
    with ChatClient(stub.url, options=ClientOptions(retries=0)) as chat:
        t = time.perf_counter()
        for _ in range(n):
            got = chat.complete(chat_body(MODEL, prompt, jpegs), key="bench")
            assert got.content == ANSWER
        return (time.perf_counter() - t) / n


def stage(stub: RemoteStub, samples: Path, tmp: Path, k: int) -> tuple[float, int]:
    out = tmp / f"cot{k}"
    cfg = replace(cot.PRESETS["default"], model=MODEL)
    t = time.perf_counter()
    res = cot.run(cfg, samples, out, endpoint=stub.url, client=ClientOptions(concurrency=1, retries=0), progress=False)
    dt = time.perf_counter() - t
    n = res.manifest["stats"]["run"]["answers_requested"]
    shutil.rmtree(out)
    shutil.rmtree(cot.default_cache_dir(out))
    return dt / n, n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=4, help="synthetic 40 s walks for the stage run")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-cot-"))
    try:
        for i in range(args.episodes):
            make_episode(tmp / "eps", f"bench_{i:02d}", seed=i, spec=WalkSpec(), recording_id=f"rec_{i}")
        ep = read_episode(tmp / "eps" / "bench_00")
        jpegs = [ep.checked_frame(5 * k, decode=False) for k in range(len(PROMPT_SLOTS))]
        prompt = build_prompt([[-0.1, -4.8], [-0.1, -3.6], [0.0, -2.4], [0.0, -1.2], [0.0, 0.0], [1.5, 9.3]])
        body = json.dumps(chat_body(MODEL, prompt, jpegs), separators=(",", ":")).encode()
        build_samples.run(build_samples.PRESETS["default"], [tmp / "eps"], tmp / "samples", progress=False)
        with RemoteStub() as stub:
            bare(stub, body, 20)  # warm up both ends
            client(stub, prompt, jpegs, 20)
            b_s, c_s, s_s = [], [], []
            for k in range(args.repeats):  # interleaved: drift on a shared machine hits both alike
                b_s.append(bare(stub, body, args.requests))
                c_s.append(client(stub, prompt, jpegs, args.requests))
                per, n_stage = stage(stub, tmp / "samples", tmp, k)
                s_s.append(per)
        b, c, s = statistics.median(b_s), statistics.median(c_s), statistics.median(s_s)
        print(f"request body: {len(body) / 1024:.1f} KiB (5 JPEGs of {ep.meta.camera.width}x{ep.meta.camera.height}), "
              f"{args.requests} requests x {args.repeats}, stage: {n_stage} samples")
        print(f"bare HTTP round trip      {b * 1e3:8.3f} ms/request")
        print(f"ChatClient.complete       {c * 1e3:8.3f} ms/request (+{(c - b) * 1e6:.0f} us)")
        print(f"cot stage, per sample     {s * 1e3:8.3f} ms/sample (+{(s - b) * 1e6:.0f} us)")
        return report([("client / bare HTTP round trip", c / b, "<= 1.5x", c / b <= 1.5),
                       ("stage per sample / bare HTTP round trip", s / b, "none", None),
                       ("stage overhead per sample (ms)", (s - b) * 1e3, "<= 2 ms", (s - b) * 1e3 <= 2.0)])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
