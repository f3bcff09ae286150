"""Stage `cot`: point-goal samples -> a VLM's navigation chain-of-thought -> `cog_cot` shards.

    run(cfg, samples_dir, out_dir, endpoint="http://127.0.0.1:8000/v1") -> StageResult

For each sample of a build-samples dataset (in its file order, at most `cfg.limit`): the paper's prompt
(`socnav_data.cog.cot`: four past positions, the current one and the goal in the template's frame, with
the observations o_{t-4}..o_t) is sent to an OpenAI-compatible chat-completions endpoint
(`socnav_data.io.openai_client`, `ClientOptions.concurrency` requests at a time); the answer is parsed
strictly and compared with the action the sample's true future implies. One row of `sample.cot.v1` per
accepted answer, in `cog_cot/{split}-NNNNN.parquet` (the sample's own split); a disagreement is flagged
(`agrees`), never dropped, and the agreement rate goes into the manifest. Rejected answers are counted by
reason and kept, with the raw answer, in `rejects.jsonl`.

Cache and resuming. Every answer (accepted or not) is stored as soon as it arrives in the cache folder
(default `<out>.cache/`, beside the output: the output folder itself is replaced atomically), one JSON
file per sha256 of (model, prompt sha256, images sha256, temperature, max_tokens, seed). A rerun after a
kill, or after endpoint failures, pays only for what it has no answer for. Endpoint failures (after the
client's retries) are counted skips, listed in the manifest; after `max_consecutive_failures` failures in
a row the stage stops sending and counts the rest as not sent. Such an output is marked incomplete
(`stats.pending`), and the same command run again resumes it (no --overwrite needed). When every request
failed, nothing is written: `EndpointDownError` names the URL and what to check.

Samples not sent: any of history slots 1..5 masked (`masked_history`) or no valid future waypoint
(`no_future`) are counted drops; an unmasked slot without a JPEG (`no_images`) or with bytes that are
not one (`bad_image`) is a listed skip. Same answers give byte-identical shards and rejects file; the
manifest's `stats.run` (requests sent, cache hits, retried failures) describes the run itself.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from annotated_types import Interval

from socnav_data.cog.cot import (
    ACTIONS,
    PROMPT_SLOTS,
    PROMPT_VERSION,
    build_prompt,
    images_digest,
    implied_action,
    parse_answer,
    scene_coords,
)
from socnav_data.config import NonNegativeFloat, PositiveInt
from socnav_data.errors import ConfigError, NoSamplesError
from socnav_data.exports import sample_files
from socnav_data.io.images import looks_like_jpeg
from socnav_data.io.openai_client import (
    ChatClient,
    ClientOptions,
    Completion,
    EndpointDownError,
    EndpointError,
    chat_body,
    public_url,
)
from socnav_data.io.shards import OBS_COLUMNS, ShardWriter, iter_row_groups, open_shard, row_jpegs, table_columns
from socnav_data.manifest import (
    canonical_json,
    config_dict,
    inputs_digest,
    samples_manifest,
    sha256_file,
    sha256_text,
    write_manifest,
    write_text_atomic,
)
from socnav_data.splits import SPLITS

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "cot"
SCHEMA = "sample.cot.v1"
FAMILY = "cog_cot"
REJECTS = "rejects.jsonl"
CACHE_SUFFIX = ".cache"
log = logging.getLogger(__name__)

_COLUMNS = ["key", "dataset", "split", "episode_id", "recording_id", "anchor_stamp_ns", "history_mask",
            "history_xy_m", "future_mask", "future_xy_m", "goal_xy_m", "image_width", "image_height"]


@dataclass(frozen=True)
class Config:
    """cot parameters: what decides the answers and the rows (the endpoint, cache and client are arguments)."""

    model: str = ""  # the name the endpoint serves (required; GET {endpoint}/models lists them)
    temperature: NonNegativeFloat = 0.0
    max_tokens: PositiveInt = 1024
    request_seed: int | None = None  # sent as the request's `seed` where given (vLLM, SGLang honour it)
    limit: PositiveInt | None = None  # at most this many samples sent (the first, in dataset order)
    coord_decimals: Annotated[int, Interval(ge=0, le=6)] = 2
    stop_radius_m: NonNegativeFloat = 0.2  # implied action: Stay Still below this displacement
    action_horizon: Annotated[int, Interval(ge=1, le=5)] = 5  # implied action: the furthest valid of these waypoints
    rows_per_file: PositiveInt = 1000
    row_group_rows: PositiveInt = 100


PRESETS: dict[str, Config] = {
    "default": Config(),
    "small": Config(rows_per_file=40, row_group_rows=10),
}


@dataclass(frozen=True)
class _Item:
    """One sample ready to send."""

    key: str
    meta: dict[str, Any]  # the row's source columns (dataset, split, ids, stamp, image size)
    coords: list[list[float]]
    prompt: str
    prompt_sha256: str
    jpegs: tuple[bytes, ...]
    images_sha256: str
    implied: str
    cache_key: str


@dataclass
class _Tally:
    read: int = 0
    eligible: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    skipped: list[dict[str, str]] = field(default_factory=list)
    cache_hits: int = 0
    fetched: int = 0
    not_sent: int = 0
    first_not_sent: str | None = None
    last_error: EndpointError | None = None
    rejects: list[dict[str, Any]] = field(default_factory=list)


class AnswerCache:
    """Answers on disk, one JSON file per cache key (`<root>/<key[:2]>/<key>.json`), written to a unique
    temporary name and renamed (two writers of one key never collide). An unreadable file is a miss."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> Completion | None:
        path = self.path(key)
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            if doc.get("cache_key") != key or not isinstance(doc.get("content"), str):
                raise ValueError("not an entry of this key")
        except FileNotFoundError:
            return None
        except (OSError, ValueError, AttributeError) as exc:
            log.warning("%s: unreadable cache entry (%s): asking again", path, exc)
            return None
        return Completion(doc["content"], doc.get("finish_reason"), doc.get("served_model"), doc.get("usage") or {}, 0)

    def put(self, key: str, item: _Item, model: str, params: dict[str, Any], answer: Completion) -> None:
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"cache_key": key, "model": model, "params": params, "prompt_version": PROMPT_VERSION,
               "prompt_sha256": item.prompt_sha256, "images_sha256": item.images_sha256, "content": answer.content,
               "finish_reason": answer.finish_reason, "served_model": answer.model, "usage": answer.usage}
        # Renamed into place but not fsynced: a torn entry after a power cut reads as a miss (asked again),
        # and an fsync per answer would cost more than the request itself against a fast local server.
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(json.dumps(doc, indent=1, sort_keys=True) + "\n")
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def default_cache_dir(out_dir: Path) -> Path:
    """`<out>.cache/` beside the output folder."""
    out_dir = Path(out_dir)
    return out_dir.parent / f"{out_dir.name}{CACHE_SUFFIX}"


def _params(cfg: Config) -> dict[str, Any]:
    return {"temperature": cfg.temperature, "max_tokens": cfg.max_tokens, "seed": cfg.request_seed}


def cache_key(model: str, prompt_sha256: str, images_sha256: str, params: dict[str, Any]) -> str:
    """sha256 of (model, prompt sha256, images sha256, the sampling parameters): one answer's identity."""
    return sha256_text(canonical_json({"model": model, "prompt_sha256": prompt_sha256,
                                       "images_sha256": images_sha256, "params": params}))


def run(cfg: Config, samples_dir: Path, out_dir: Path, *, endpoint: str, cache_dir: Path | None = None,
        client: ClientOptions | None = None, overwrite: bool = False, progress: bool = True, verify: bool = False,
        sleep: Callable[[float], None] = time.sleep) -> StageResult:
    """Write `cog_cot` shards for the samples of `samples_dir` (a build-samples output) into `out_dir`.

    Args:
        endpoint: the API base, e.g. `http://127.0.0.1:8000/v1`.
        cache_dir: where answers are kept (default `<out>.cache/`).
        client: concurrency, timeouts, retries and the API key's environment variable (`ClientOptions`).
        sleep: the wait between retries (tests record it).

    Raises `ConfigError` (no model, a bad URL), `NotASamplesDatasetError`, `EndpointDownError` (every
    request failed), `NoSamplesError` (no sample to send, or every answer rejected).
    """
    samples_dir, out_dir = Path(samples_dir), Path(out_dir)
    opts = client or ClientOptions()
    if not cfg.model.strip():
        raise ConfigError(None, "model", "no model named", "pass --model NAME: the name the endpoint serves "
                          f"(GET {public_url(endpoint).rstrip('/')}/models lists them)")
    cache_dir = Path(cache_dir) if cache_dir else default_cache_dir(out_dir)
    for folder, what in ((out_dir, "the output (replaced as a whole on every run)"), (samples_dir, "the input samples")):
        if cache_dir.resolve().is_relative_to(folder.resolve()):
            raise ConfigError(cache_dir, "cache", f"lies inside {what}",
                              f"keep it beside them (default {default_cache_dir(out_dir)})")
    api_key = os.environ.get(opts.api_key_env) or None
    chat = ChatClient(endpoint, api_key=api_key, options=opts, sleep=sleep)  # a bad URL fails here, before any work
    log.info("cot config: %s; endpoint %s, cache %s, API key from $%s (%s)", json.dumps(config_dict(cfg), sort_keys=True),
             chat.url, cache_dir, opts.api_key_env, "set" if api_key else "not set: no Authorization header")
    try:
        with guarded_output(out_dir, [samples_dir]):
            return _run(cfg, samples_dir, out_dir, chat, cache_dir, opts, overwrite, progress, verify)
    finally:
        chat.close()


def _run(cfg: Config, samples_dir: Path, out_dir: Path, chat: ChatClient, cache_dir: Path, opts: ClientOptions,
         overwrite: bool, progress: bool, verify: bool) -> StageResult:
    src = samples_manifest(samples_dir)
    files = sample_files(samples_dir, src)
    listed = {f["path"]: f["sha256"] for f in src["files"]}
    inputs_list = [{"id": rel, "sha256": listed[rel]} for rel in files]
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None and not done["stats"].get("pending"):
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    if done is not None:
        log.info("%s: %d sample(s) had no answer last time: resuming", out_dir, done["stats"]["pending"])
    staging = partial_dir(out_dir)
    if staging.exists():  # an interrupted earlier run: its answers are in the cache, the rows are rebuilt
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    try:
        tally = _Tally()
        manifest = _build(cfg, samples_dir, files, staging, chat, AnswerCache(cache_dir), opts, progress, tally)
        manifest.update({"config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
                         "inputs_digest": digest, "splits": dict(sorted(src.get("splits", {}).items()))})
        _check_outcome(manifest, tally, chat, cache_dir, staging)
        write_manifest(staging, manifest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest)


def _items(samples_dir: Path, files: list[str], cfg: Config, tally: _Tally) -> Iterator[_Item]:
    """The samples to send, in dataset order; drops and skips recorded in `tally`."""
    params = _params(cfg)
    for rel in files:
        path = samples_dir / rel
        names = open_shard(path).schema_arrow.names
        images = ["obs_frame", "frames"] if "obs_frame" in names else [c for c in OBS_COLUMNS if c in names]
        for table in iter_row_groups(path, columns=_COLUMNS + images):
            cols = table_columns(table)
            digests: dict[int, bytes] = {}  # id of a frame's bytes (alive with `cols`) -> its sha256
            for r in range(table.num_rows):
                if cfg.limit is not None and tally.eligible >= cfg.limit:
                    return
                tally.read += 1
                item = _item(cols, r, cfg, params, tally, digests)
                if item is not None:
                    tally.eligible += 1
                    yield item


def _item(cols: dict[str, Any], r: int, cfg: Config, params: dict[str, Any], tally: _Tally,
          digests: dict[int, bytes]) -> _Item | None:
    key = cols["key"][r]
    if not cols["history_mask"][r][list(PROMPT_SLOTS)].all():
        tally.dropped["masked_history"] += 1
        return None
    implied = implied_action(cols["future_xy_m"][r], cols["future_mask"][r], stop_radius_m=cfg.stop_radius_m,
                             horizon=cfg.action_horizon)
    if implied is None:
        tally.dropped["no_future"] += 1
        return None
    jpegs = row_jpegs(cols, r)
    sent = [jpegs[k] for k in PROMPT_SLOTS]
    missing = [f"o_t-{5 - k}" if k < 5 else "o_t" for k, j in zip(PROMPT_SLOTS, sent, strict=True) if not j]
    if missing:
        tally.skipped.append({"item": key, "code": "no_images",
                              "reason": f"unmasked observation(s) {', '.join(missing)} hold no image"})
        return None
    bad = [f"o_t-{5 - k}" if k < 5 else "o_t" for k, j in zip(PROMPT_SLOTS, sent, strict=True) if not looks_like_jpeg(j)]
    if bad:
        tally.skipped.append({"item": key, "code": "bad_image", "reason": f"observation(s) {', '.join(bad)} are not JPEGs"})
        return None
    coords = scene_coords(cols["history_xy_m"][r], cols["goal_xy_m"][r], cfg.coord_decimals)
    prompt = build_prompt(coords, cfg.coord_decimals)
    prompt_sha = sha256_text(prompt)
    for j in sent:
        if id(j) not in digests:
            digests[id(j)] = hashlib.sha256(j).digest()
    images_sha = images_digest(sent, [digests[id(j)] for j in sent])
    meta = {name: cols[name][r] for name in ("dataset", "split", "episode_id", "recording_id")}
    meta.update(anchor_stamp_ns=int(cols["anchor_stamp_ns"][r]), image_width=int(cols["image_width"][r]),
                image_height=int(cols["image_height"][r]))
    return _Item(key, meta, coords, prompt, prompt_sha, tuple(sent), images_sha, implied,
                 cache_key(cfg.model, prompt_sha, images_sha, params))


def _answers(items: Iterator[_Item], chat: ChatClient, cache: AnswerCache, cfg: Config, opts: ClientOptions,
             tally: _Tally) -> Iterator[tuple[_Item, Completion | EndpointError | None]]:
    """Each item with its answer (from the cache, or asked for), an `EndpointError`, or None (not sent:
    the endpoint failed too often in a row), in the items' order; at most `2 * concurrency` items held."""
    params = _params(cfg)

    def ask(item: _Item) -> Completion:
        body = chat_body(cfg.model, item.prompt, item.jpegs, temperature=cfg.temperature, max_tokens=cfg.max_tokens,
                         seed=cfg.request_seed)
        answer = chat.complete(body, key=item.cache_key)
        cache.put(item.cache_key, item, cfg.model, params, answer)
        return answer

    window: deque[tuple[_Item, Future[Completion] | Completion | None]] = deque()
    asked: dict[str, Future[Completion]] = {}  # cache key -> its request (a duplicate sample waits for it)
    failures = 0
    stopped = False
    pool = ThreadPoolExecutor(max_workers=opts.concurrency, thread_name_prefix="cot-request")

    def pop() -> tuple[_Item, Completion | EndpointError | None]:
        nonlocal failures, stopped
        item, pending = window.popleft()
        if pending is None or isinstance(pending, Completion):
            return item, pending
        if stopped and pending.cancel():
            tally.fetched -= 1
            return item, None
        try:
            answer: Completion | EndpointError = pending.result()
            failures = 0
        except EndpointError as exc:
            answer = exc
            failures += 1
            if failures >= opts.max_consecutive_failures and not stopped:
                stopped = True
                log.warning("%s: %d requests in a row failed (last: %s): not sending the rest", chat.endpoint,
                            failures, exc.kind)
        return item, answer

    try:
        for item in items:
            hit = cache.get(item.cache_key)
            if hit is not None:
                tally.cache_hits += 1
                window.append((item, hit))
            elif stopped:
                window.append((item, None))
            elif item.cache_key in asked and not asked[item.cache_key].done():
                tally.cache_hits += 1
                window.append((item, asked[item.cache_key]))
            else:
                tally.fetched += 1
                asked[item.cache_key] = fut = pool.submit(ask, item)
                window.append((item, fut))
            while len(window) >= 2 * opts.concurrency:
                yield pop()
            if len(asked) > 4 * opts.concurrency:
                asked = {k: f for k, f in asked.items() if not f.done()}
        while window:
            yield pop()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _build(cfg: Config, samples_dir: Path, files: list[str], staging: Path, chat: ChatClient, cache: AnswerCache,
           opts: ClientOptions, progress: bool, tally: _Tally) -> dict[str, Any]:
    """Ask, parse, compare and write every row; the manifest without config and inputs."""
    from tqdm import tqdm

    writers: dict[str, ShardWriter] = {}
    rejects = tally.rejects
    reasons: Counter[str] = Counter()
    endpoint_errors: Counter[str] = Counter()
    confusion: dict[str, Counter[str]] = {a: Counter() for a in ACTIONS}
    by: dict[str, Counter[str]] = {k: Counter() for k in ("by_family", "by_dataset", "by_split")}
    accepted = agreements = 0
    bar = tqdm(desc="cot", unit="sample", disable=None if progress else True, leave=False, total=cfg.limit)
    try:
        for item, answer in _answers(_items(samples_dir, files, cfg, tally), chat, cache, cfg, opts, tally):
            bar.update(1)
            if answer is None:
                tally.not_sent += 1
                tally.first_not_sent = tally.first_not_sent or item.key
                continue
            if isinstance(answer, EndpointError):
                tally.last_error = answer
                endpoint_errors[answer.kind] += 1
                tally.skipped.append({"item": item.key, "code": answer.code, "reason": answer.reason})
                continue
            parsed = parse_answer(answer.content, answer.finish_reason)
            if not parsed.ok:
                reasons[parsed.reason] += 1
                rejects.append({"key": item.key, "reason": parsed.reason, "finish_reason": answer.finish_reason,
                                "answer": answer.content})
                continue
            agrees = parsed.decision == item.implied
            accepted += 1
            agreements += agrees
            confusion[item.implied][parsed.decision] += 1
            split = item.meta["split"]
            if split not in writers:
                writers[split] = ShardWriter(staging, FAMILY, split, SCHEMA, cfg.rows_per_file, cfg.row_group_rows)
            writers[split].write(_row(item, cfg, parsed.cot, parsed.decision, agrees))
            for k, v in (("by_family", FAMILY), ("by_dataset", item.meta["dataset"]), ("by_split", split)):
                by[k][v] += 1
    except BaseException as exc:
        for w in writers.values():  # stop their encoding threads before the staging folder is removed
            w.__exit__(type(exc), exc, exc.__traceback__)
        raise
    finally:
        bar.close()
    shards = [f for split in SPLITS if split in writers for f in writers[split].close()]
    files_out = [{"path": f.path, "family": f.family, "split": f.split, "samples": f.samples, "sha256": f.sha256,
                  "bytes": f.bytes} for f in shards]
    rejects_path = write_text_atomic(staging / REJECTS, "".join(json.dumps(r, sort_keys=True, ensure_ascii=False) + "\n"
                                                                for r in rejects))
    skipped = list(tally.skipped)
    if tally.not_sent:
        skipped.append({"item": tally.first_not_sent, "code": "endpoint_not_sent",
                        "reason": f"{tally.not_sent} sample(s) from this one on not sent after "
                        f"{opts.max_consecutive_failures} failed requests in a row; rerun to resume"})
    counts: dict[str, Any] = {"total": accepted}
    counts.update({k: dict(sorted(v.items())) for k, v in by.items() if v})
    answered = accepted + len(rejects)
    pending = sum(endpoint_errors.values()) + tally.not_sent
    skip_codes = Counter(s["code"] for s in tally.skipped)
    if tally.not_sent:
        skip_codes["endpoint_not_sent"] += tally.not_sent
    stats = {
        "model": cfg.model, "prompt_version": PROMPT_VERSION, "samples_read": tally.read, "eligible": tally.eligible,
        "dropped": dict(sorted(tally.dropped.items())), "skipped": dict(sorted(skip_codes.items())),
        "answered": answered, "accepted": accepted, "rejected": len(rejects), "rejects": dict(sorted(reasons.items())),
        "rejects_file": {"path": REJECTS, "lines": len(rejects), "sha256": sha256_file(rejects_path)},
        "agreements": agreements, "agreement_rate": round(agreements / accepted, 4) if accepted else None,
        "confusion": {a: dict(sorted(c.items())) for a, c in confusion.items() if c},
        "endpoint_errors": dict(sorted(endpoint_errors.items())), "pending": pending,
        "run": {"requests": chat.attempts, "answers_requested": tally.fetched, "cache_hits": tally.cache_hits,
                "failed_attempts": dict(sorted(chat.failures.items()))},
    }
    return {"stage": STAGE, "kind": SCHEMA, "files": files_out, "counts": counts,
            "skipped": sorted(skipped, key=lambda s: s["item"]), "stats": stats}


def _row(item: _Item, cfg: Config, cot: str, decision: str, agrees: bool) -> dict[str, Any]:
    m = item.meta
    return {"key": item.key, "family": FAMILY, "dataset": m["dataset"], "split": m["split"],
            "episode_id": m["episode_id"], "recording_id": m["recording_id"], "anchor_stamp_ns": m["anchor_stamp_ns"],
            "model": cfg.model, "prompt_version": PROMPT_VERSION, "prompt_sha256": item.prompt_sha256,
            "images_sha256": item.images_sha256, "scene_xy": item.coords, "cot": cot, "decision": decision,
            "implied_action": item.implied, "agrees": agrees, "image_width": m["image_width"],
            "image_height": m["image_height"], "image_jpeg": item.jpegs[-1]}


def _check_outcome(manifest: dict[str, Any], tally: _Tally, chat: ChatClient, cache_dir: Path, staging: Path) -> None:
    """Raise when the run produced nothing: every request failed, nothing to send, or every answer rejected."""
    st = manifest["stats"]
    rejects = tally.rejects
    if st["answered"] == 0 and st["pending"]:
        kinds = ", ".join(f"{k}={v}" for k, v in st["endpoint_errors"].items())
        last = tally.last_error
        hint = (last.hint if last is not None and last.hint else
                f"check that the server is up and serves the model (GET {chat.url}/models) and that the URL is the "
                "API base, e.g. http://127.0.0.1:8000/v1")
        raise EndpointDownError(chat.endpoint, None, f"every request failed ({kinds or 'none answered'}; "
                                f"{st['pending']} sample(s) without an answer); nothing written"
                                + (f"; last: {last.reason}" if last is not None else ""),
                                f"{hint}; a rerun resumes from the answers cached in {cache_dir}")
    if st["eligible"] == 0:
        causes = Counter(st["dropped"]) + Counter(st["skipped"])
        raise NoSamplesError(None, None, f"no sample to send from {st['samples_read']} read: "
                             + (", ".join(f"{k}={v}" for k, v in causes.most_common()) or "the dataset is empty"),
                             "samples need o_{t-4}..o_t unmasked (anchors at least 4 s into an Episode at 1 Hz)")
    if st["accepted"] == 0 and st["answered"]:
        kept = cache_dir / REJECTS
        cache_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(staging / REJECTS, kept)
        reasons = ", ".join(f"{k}={v}" for k, v in Counter(st["rejects"]).most_common())
        example = (rejects[0]["answer"] or "")[:160] if rejects else ""
        raise NoSamplesError(kept, None, f"every answer ({st['answered']}) was rejected: {reasons}; first: {example!r}",
                             "the model ignores the [CoT]...[\\CoT][Decision]...[\\Decision] format: see the rejects "
                             "kept here; try another model or a larger max_tokens")


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    c, st = manifest["counts"], manifest["stats"]
    head = "cot (up to date)" if skipped else "cot"
    splits = " ".join(f"{k}={v}" for k, v in c.get("by_split", {}).items())
    rejects = " ".join(f"{k}={v}" for k, v in st["rejects"].items()) or "none"
    drops = " ".join(f"{k}={v}" for k, v in {**st["dropped"], **st["skipped"]}.items()) or "none"
    run = st["run"]
    return (f"{head}: rows={c['total']} {splits} agreement={st['agreement_rate']} rejected={st['rejected']} ({rejects}) "
            f"not sent: {drops} pending={st['pending']} requests={run['requests']} cache_hits={run['cache_hits']}")
