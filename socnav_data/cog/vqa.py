"""General VQA (paper section 3, D_cog): annotation files -> conversations, images -> JPEG bytes.

Two input formats, one record each:
  - LLaVA conversation JSON: a list of `{"id", "image": "rel/path.jpg", "conversations": [{"from":
    "human", "value": "<image>\\n..."}, {"from": "gpt", "value": "..."}, ...]}` (multi-turn; `system`
    turns allowed first). An entry without image is text-only (`NoImageError`: our family is visual).
  - Plain JSONL: one `{"image", "question", "answer"}` (optionally `"id"`) a line; a line may also be
    a LLaVA entry (`conversations`).

    src = VqaFile(path)                     # format from the suffix (.jsonl/.ndjson, else a JSON list)
    for rec in src.records(): ...           # Record(where, ordinal, obj) or its MalformedLineError
    entry = parse_entry(rec)                # VqaEntry: id, image path, turns; typed errors
    img = load_image(images_dir, entry.image)  # VqaImage: JPEG bytes, size, source sha256, reencoded

Turns are normalised: roles `user`/`assistant`/`system` (LLaVA's `human`/`gpt`), texts stripped with
the `<image>` placeholder removed (the image precedes the first user turn), then the order checked:
an optional system turn, user and assistant alternating from a user turn to an assistant turn.
A JPEG is kept as its bytes once a strict decode accepts it; other formats OpenCV reads (PNG, WebP,
BMP, TIFF) are re-encoded as JPEG. Every per-entry failure is a `VqaError` whose `code` is the skip
reason the import records; a whole file that cannot be read is a `VqaFileError` naming it.
"""

from __future__ import annotations

import hashlib
import json
import re
import unicodedata
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..errors import SocnavError
from ..io.images import JPEG_SOI, ImageError, decode_jpeg, encode_jpeg
from ..io.jpeg import check_jpeg

ROLES = ("system", "user", "assistant")
IMAGE_TOKEN = "<image>"
FORMATS = ("auto", "llava", "jsonl")
_ROLE_NAMES = {"human": "user", "user": "user", "gpt": "assistant", "assistant": "assistant", "system": "system"}
_JSONL_SUFFIXES = (".jsonl", ".ndjson")
_MAX_ID = 100  # longer ids are cut and made unique by a hash of the whole


class VqaError(SocnavError):
    """One VQA entry cannot be imported; subclasses say why (their `code` is the skip reason)."""

    code = "bad_vqa_entry"


class VqaFileError(VqaError):
    """A whole annotation file is unreadable: not JSON, not a list of entries, not UTF-8, missing."""

    code = "bad_vqa_file"


class MalformedLineError(VqaError):
    """A JSONL line that is not JSON."""

    code = "malformed_line"


class MalformedEntryError(VqaError):
    """An entry that is JSON but not a VQA record: fields missing or mistyped, turns out of order, empty."""

    code = "malformed_entry"


class NoImageError(VqaError):
    """A text-only entry (no image): the family is visual."""

    code = "no_image"


class MultiImageError(VqaError):
    """An entry with several images (this family holds one image a row)."""

    code = "multi_image"


class ImageMissingError(VqaError):
    """The entry's image file does not exist under the images folder."""

    code = "image_missing"


class ImageOutsideError(VqaError):
    """The entry's image path is absolute or climbs out of the images folder (`..`): not read."""

    code = "image_outside"


class ImageUnreadableError(VqaError):
    """The image file exists but does not decode (corrupt, truncated, empty, not an image)."""

    code = "image_unreadable"


@dataclass(frozen=True)
class Record:
    """One raw record: where it is (`file:line` for JSONL, from 1; `file[index]` for a JSON list, from 0),
    its ordinal (that line or index) and the parsed JSON value, or the error of a line that is not JSON."""

    where: str
    ordinal: int
    obj: Any = None
    error: MalformedLineError | None = None


@dataclass(frozen=True)
class VqaEntry:
    """One parsed entry: its id as given (None without), its image path, its turns (roles, texts)."""

    where: str
    ordinal: int
    source_id: str | None
    image: str
    roles: tuple[str, ...]
    texts: tuple[str, ...]


@dataclass(frozen=True)
class VqaImage:
    """An image ready for a row: JPEG bytes, size in pixels, sha256 of the source file, re-encoded or not."""

    jpeg: bytes
    width: int
    height: int
    sha256: str
    reencoded: bool


def detect_format(path: Path, fmt: str = "auto") -> Literal["llava", "jsonl"]:
    """`llava` or `jsonl`: as given, else from the suffix (.jsonl/.ndjson: JSONL; anything else a JSON list)."""
    if fmt not in FORMATS:
        raise VqaFileError(path, "format", f"unknown format '{fmt}'", f"use one of {', '.join(FORMATS)}")
    if fmt != "auto":
        return fmt  # type: ignore[return-value]
    return "jsonl" if Path(path).suffix.lower() in _JSONL_SUFFIXES else "llava"


class VqaFile:
    """An annotation file. A JSON list (LLaVA) is read and checked on opening (`VqaFileError` naming
    the file when it is not a JSON list); JSONL is read line by line on each `records()`."""

    def __init__(self, path: Path, fmt: str = "auto") -> None:
        self.path = Path(path)
        self.format = detect_format(self.path, fmt)
        self.name = self.path.name
        self._items: list[Any] | None = None
        if not self.path.is_file():
            raise VqaFileError(self.path, None, "no such file", "give a LLaVA .json or a question/answer .jsonl file")
        if self.format == "llava":
            self._items = self._load_list()
        else:
            self._check_text()

    def _load_list(self) -> list[Any]:
        try:
            obj = json.loads(self.path.read_bytes().decode("utf-8-sig"))  # a BOM some editors write is no content
        except UnicodeDecodeError as exc:
            raise VqaFileError(self.path, None, f"not UTF-8 text (byte {exc.start}): is this a JSON file?") from exc
        except json.JSONDecodeError as exc:
            hint = "a file of one JSON object a line needs the suffix .jsonl (or format=jsonl)" if exc.pos > 0 else None
            raise VqaFileError(self.path, None, f"invalid JSON: {exc}", hint) from exc
        except OSError as exc:
            raise VqaFileError(self.path, None, f"cannot read: {exc}") from exc
        if not isinstance(obj, list):
            raise VqaFileError(self.path, None, f"a JSON {type(obj).__name__}, expected a list of LLaVA entries",
                               "LLaVA files are a JSON list of {id, image, conversations}; a file of one JSON "
                               "object a line needs the suffix .jsonl (or format=jsonl)")
        return obj

    def _check_text(self) -> None:
        try:
            with open(self.path, "rb") as fh:
                head = fh.read(1 << 16)
        except OSError as exc:
            raise VqaFileError(self.path, None, f"cannot read: {exc}") from exc
        if b"\x00" in head:
            raise VqaFileError(self.path, None, "binary data (a NUL byte), not JSON lines")

    def records(self) -> Iterator[Record]:
        """Every record in file order."""
        if self._items is not None:
            for i, obj in enumerate(self._items):
                yield Record(f"{self.name}[{i}]", i, obj)
            return
        try:
            with open(self.path, encoding="utf-8-sig") as fh:
                for n, line in enumerate(fh, 1):
                    if not line.strip():
                        continue
                    where = f"{self.name}:{n}"
                    try:
                        yield Record(where, n, json.loads(line))
                    except json.JSONDecodeError as exc:
                        yield Record(where, n, error=MalformedLineError(where, None, f"not JSON: {exc.msg} (column {exc.colno})"))
        except UnicodeDecodeError as exc:
            raise VqaFileError(self.path, None, f"not UTF-8 text (byte {exc.start})") from exc
        except OSError as exc:
            raise VqaFileError(self.path, None, f"cannot read: {exc}") from exc


def image_paths(obj: Any) -> list[str]:
    """The image path(s) a raw record names (for the input digest), without checking anything else."""
    if not isinstance(obj, dict):
        return []
    img = obj.get("image")
    if isinstance(img, str):
        return [img] if img else []
    if isinstance(img, list):
        return [p for p in img if isinstance(p, str) and p]
    return []


def parse_entry(rec: Record) -> VqaEntry:
    """A raw record -> `VqaEntry`; raises the `VqaError` saying why it is not importable."""
    if rec.error is not None:
        raise rec.error
    obj, where = rec.obj, rec.where
    if not isinstance(obj, dict):
        raise MalformedEntryError(where, None, f"a JSON {type(obj).__name__}, expected an object")
    if "conversations" in obj:
        roles, texts = _llava_turns(obj["conversations"], where)
    elif "question" in obj or "answer" in obj:
        roles, texts = _qa_turns(obj, where)
    else:
        raise MalformedEntryError(where, None, "neither 'conversations' (LLaVA) nor 'question' and 'answer'")
    image = _one_image(obj.get("image"), where)
    raw_id = obj.get("id")
    if isinstance(raw_id, bool) or (raw_id is not None and not isinstance(raw_id, (str, int))):
        raise MalformedEntryError(where, "id", f"a {type(raw_id).__name__}, expected a string or an integer")
    source_id = None if raw_id is None or raw_id == "" else str(raw_id)
    check_turns(roles, where)
    return VqaEntry(where, rec.ordinal, source_id, image, roles, texts)


def _one_image(img: Any, where: str) -> str:
    if img is None or img == "" or img == []:
        raise NoImageError(where, "image", "text-only entry (no image)")
    if isinstance(img, list):
        if len(img) > 1:
            raise MultiImageError(where, "image", f"{len(img)} images; this family holds one a row")
        img = img[0]
    if not isinstance(img, str) or not img:
        raise MalformedEntryError(where, "image", f"{img!r} is not an image path")
    return img


def _clean(text: str) -> tuple[str, bool]:
    """(text stripped with every <image> placeholder removed, whether it held one)."""
    held = IMAGE_TOKEN in text
    return (text.replace(IMAGE_TOKEN, "").strip() if held else text.strip()), held


def _llava_turns(conv: Any, where: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    if not isinstance(conv, list) or not conv:
        raise MalformedEntryError(where, "conversations", "not a non-empty list of turns")
    roles, texts = [], []
    for i, turn in enumerate(conv):
        if not isinstance(turn, dict) or not isinstance(turn.get("value"), str) or not isinstance(turn.get("from"), str):
            raise MalformedEntryError(where, f"conversations[{i}]", "expected {\"from\": str, \"value\": str}")
        role = _ROLE_NAMES.get(turn["from"].strip().lower())
        if role is None:
            raise MalformedEntryError(where, f"conversations[{i}].from", f"unknown role '{turn['from']}' "
                                      f"(known: {', '.join(sorted(_ROLE_NAMES))})")
        text, held = _clean(turn["value"])
        if not text and not (held and role == "user"):
            raise MalformedEntryError(where, f"conversations[{i}].value", "empty turn")
        roles.append(role)
        texts.append(text)
    return tuple(roles), tuple(texts)


def _qa_turns(obj: dict[str, Any], where: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    out = []
    for name in ("question", "answer"):
        value = obj.get(name)
        if not isinstance(value, str):
            raise MalformedEntryError(where, name, "missing" if value is None else f"a {type(value).__name__}, expected a string")
        text, held = _clean(value)
        if not text and not (held and name == "question"):
            raise MalformedEntryError(where, name, "empty")
        out.append(text)
    return ("user", "assistant"), (out[0], out[1])


def turn_order_problem(roles: tuple[str, ...] | list[str]) -> str | None:
    """Why a role sequence is not [system] user assistant (user assistant)*, else None."""
    rest = list(roles[1:] if roles and roles[0] == "system" else roles)
    if len(rest) < 2:
        return f"{len(rest)} turn(s) besides a system turn, expected at least a user and an assistant turn"
    for i, role in enumerate(rest):
        want = "user" if i % 2 == 0 else "assistant"
        if role != want:
            offset = len(roles) - len(rest)
            return f"turn {i + offset} is {role}, expected {want} (user and assistant alternate from a user turn)"
    if rest[-1] != "assistant":
        return "the last turn is a user turn without an answer"
    return None


def check_turns(roles: tuple[str, ...], where: str) -> None:
    """Raise `MalformedEntryError` when the turns are out of order (see `turn_order_problem`)."""
    problem = turn_order_problem(roles)
    if problem:
        raise MalformedEntryError(where, "turns", problem)


def normalised_question(texts: tuple[str, ...] | list[str], roles: tuple[str, ...] | list[str]) -> str:
    """The first user turn as the dedup key sees it: NFKC, casefolded, whitespace collapsed."""
    first = next((t for t, r in zip(texts, roles, strict=True) if r == "user"), "")
    return " ".join(unicodedata.normalize("NFKC", first).casefold().split())


def dedup_key(image_sha256: str, texts: tuple[str, ...] | list[str], roles: tuple[str, ...] | list[str]) -> str:
    """sha256 of (image sha256, normalised first question): rows with equal keys are duplicates."""
    return hashlib.sha256(f"{image_sha256}\x00{normalised_question(texts, roles)}".encode()).hexdigest()


_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def safe_id(raw: str | None) -> str | None:
    """An id as a key part: runs of characters other than [A-Za-z0-9_.-] become '_', a leading '.' or '-'
    becomes '_', ids over 100 characters are cut and end in 16 hex digits of their sha1. None for none."""
    if raw is None:
        return None
    s = _UNSAFE.sub("_", raw)
    if not s:
        return None
    if s[0] in ".-":
        s = "_" + s[1:]
    if len(s) > _MAX_ID:
        s = f"{s[:_MAX_ID - 17]}_{hashlib.sha1(raw.encode()).hexdigest()[:16]}"
    return s


def name_part(text: str) -> str:
    """A dataset or source name as the schema wants it: lower case, runs of other characters as '_'."""
    return re.sub(r"[^a-z0-9_]+", "_", text.lower()).strip("_") or "unnamed"


def image_path(images_dir: Path, rel: str, where: str) -> Path:
    """The file of image path `rel` under `images_dir`; `ImageOutsideError` for an absolute path or one
    with `..` (symbolic links inside the folder are followed: datasets are often linked in)."""
    posix, win = PurePosixPath(rel.replace("\\", "/")), PureWindowsPath(rel)
    if posix.is_absolute() or win.is_absolute() or win.drive or ".." in posix.parts:
        raise ImageOutsideError(where, "image", f"'{rel}' is not a path inside the images folder")
    return Path(images_dir) / posix


def load_image(images_dir: Path, rel: str, where: str, quality: int = 95) -> VqaImage:
    """Read image `rel` of `images_dir` as a `VqaImage`; raises the `VqaError` saying why it cannot be."""
    path = image_path(images_dir, rel, where)
    try:
        data = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError) as exc:
        raise ImageMissingError(where, "image", f"'{rel}' not found in the images folder") from exc
    except IsADirectoryError as exc:
        raise ImageMissingError(where, "image", f"'{rel}' is a folder, not an image file") from exc
    except OSError as exc:
        raise ImageUnreadableError(where, "image", f"'{rel}' cannot be read: {exc.strerror or exc}") from exc
    return image_from_bytes(data, rel, where, quality)


def image_from_bytes(data: bytes, rel: str, where: str, quality: int = 95) -> VqaImage:
    """Source image bytes -> `VqaImage`: a JPEG as it is (after a strict check: corrupt or truncated
    data is refused, not "recovered"), any other format OpenCV reads re-encoded at `quality`."""
    sha = hashlib.sha256(data).hexdigest()
    if not data:
        raise ImageUnreadableError(where, "image", f"'{rel}' is empty (0 bytes)")
    if data[:2] == JPEG_SOI:
        try:
            h, w = check_jpeg(data, decode=True, where=rel)
        except ImageError as exc:
            raise ImageUnreadableError(where, "image", f"'{rel}': {exc.reason}") from exc
        return VqaImage(data, w, h, sha, False)
    try:
        rgb = decode_jpeg(data, rel)  # OpenCV: PNG, WebP, BMP, TIFF, ...
    except ImageError as exc:
        raise ImageUnreadableError(where, "image", f"'{rel}': {exc.reason}") from exc
    jpeg = encode_jpeg(np.ascontiguousarray(rgb), quality)
    return VqaImage(jpeg, int(rgb.shape[1]), int(rgb.shape[0]), sha, True)


def row_problems(table: pa.Table, keys: list[Any]) -> list[tuple[int, str, str]]:
    """Rules of `sample.vqa.v1` rows JSON Schema cannot state, as (row, field, message): both turn lists
    have one entry a turn and the roles are in order; the key starts with the dataset; recording_id is
    image_sha256; a row that was not re-encoded holds the source bytes (sha256 of image_jpeg). Columns
    missing from `table` are not checked (the caller reports them)."""
    names = set(table.column_names)
    out: list[tuple[int, str, str]] = []
    if {"turn_roles", "turn_texts"} <= names:
        roles = table.column("turn_roles").to_pylist()
        n_texts = pc.list_value_length(table.column("turn_texts")).to_numpy(zero_copy_only=False)
        for row, rs in enumerate(roles):
            if rs is None:
                continue
            if n_texts[row] != len(rs):
                out.append((row, "turn_texts", f"{n_texts[row]} texts for {len(rs)} roles"))
            problem = turn_order_problem(rs)
            if problem:
                out.append((row, "turn_roles", problem))
    if {"key", "dataset"} <= names:
        for row, (key, ds) in enumerate(zip(keys, table.column("dataset").to_pylist(), strict=True)):
            if key is not None and ds is not None and not key.startswith(f"{ds}/"):
                out.append((row, "key", f"'{key}' does not start with its dataset '{ds}/'"))
    if {"recording_id", "image_sha256"} <= names:
        ne = pc.fill_null(pc.not_equal(table.column("recording_id"), table.column("image_sha256")), False)
        for row in np.flatnonzero(ne.to_numpy(zero_copy_only=False)):
            out.append((int(row), "recording_id", "differs from image_sha256 (the split unit is the image)"))
    if {"image_jpeg", "image_sha256", "reencoded"} <= names:
        for row, (data, sha, reencoded) in enumerate(zip(table.column("image_jpeg").to_pylist(),
                                                           table.column("image_sha256").to_pylist(),
                                                           table.column("reencoded").to_pylist(), strict=True)):
            if data and reencoded is False and hashlib.sha256(data).hexdigest() != sha:
                out.append((row, "image_sha256", "is not the sha256 of image_jpeg, and the row says it was not re-encoded"))
    return out
