"""Guards around a stage's output folder: one writer at a time, never over user data, files checked.

- `OutputLock`: an exclusive `flock` on `.{out}.lock` beside the output folder, held for the whole run,
  so a second run into the same `--out` (and its `.{out}.partial` staging folder) is refused with the
  holder's pid, host, start time and command. The kernel drops the lock when its holder dies, however
  it dies (kill -9 included), so a lock left by a dead run is recognised as stale and taken over.
- `check_location`: refuses an output that is, holds or lies inside one of the inputs (a replace would
  delete them, and a folder input would pick up the outputs on the next run).
- `file_problems`: what is wrong with the files a manifest lists (missing, other size, other sha256),
  so that an "up to date" output is one whose files are really there.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import socket
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import OutputLockedError, SocnavError, UnsafeOutputError
from .manifest import sha256_file, tree_digest

log = logging.getLogger(__name__)


def lock_path(out_dir: Path) -> Path:
    """`.{name}.lock` beside the output folder (not inside: the folder is renamed into place)."""
    return out_dir.parent / f".{out_dir.name}.lock"


def _holder_text(path: Path) -> str:
    try:
        rec = json.loads(path.read_text(errors="replace") or "{}")
    except (OSError, ValueError):
        return "an unknown process"
    if not isinstance(rec, dict):
        return "an unknown process"
    return (f"pid {rec.get('pid', '?')} on {rec.get('host', '?')}, started {rec.get('started', '?')}"
            f" ({rec.get('command', '?')})")


class OutputLock:
    """An exclusive lock on one output folder for the lifetime of a `with` block.

    Raises `OutputLockedError` (naming the holder) when another live process holds it. The lock file
    records who holds it; it is removed on release.
    """

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.path = lock_path(self.out_dir)
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            if (self.out_dir / "_manifest.json").is_file():  # a finished output on a read-only mount:
                log.info("%s: read-only (%s), not locked", self.out_dir, exc.strerror)  # it can only be up to date
                return self
            raise SocnavError(self.out_dir, None, f"cannot create the output's lock {self.path}: {exc.strerror}",
                              "pick an --out in a folder you can write") from exc
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise OutputLockedError(
                    self.out_dir, None, f"another run is writing this output: {_holder_text(self.path)}",
                    f"wait for it to finish, or pick another --out; the lock is {self.path}") from None
            try:  # the previous holder may have removed the file between our open and flock: retry
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        stale = os.read(fd, 4096)
        if stale.strip():  # its holder died without releasing (kill -9, power loss): the kernel freed it
            log.warning("%s: took over a stale lock of %s", self.out_dir, _holder_text(self.path))
        rec = {"pid": os.getpid(), "host": socket.gethostname(),
               "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": " ".join(sys.argv)[:300]}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(rec).encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # while still holding it: no one can lock the old file after
            os.close(self._fd)
            self._fd = None


def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_location(out_dir: Path, inputs: Iterable[Path]) -> None:
    """Refuse an output that is, holds or lies inside an input (paths compared after resolving links),
    or that is itself a symbolic link.

    Raises `UnsafeOutputError`; `overwrite` never lifts it.
    """
    if Path(out_dir).is_symlink():  # replacing it would replace the link, not what it points to
        raise UnsafeOutputError(out_dir, None, f"is a symbolic link (to {os.readlink(out_dir)})",
                                "pass the folder it points to as --out")
    out = Path(out_dir).resolve()
    for inp in inputs:
        src = Path(inp).resolve()
        if out == src:
            how = "is the input"
        elif _within(src, out):
            how = f"holds the input {inp}"
        elif _within(out, src):
            how = f"lies inside the input {inp}"
        else:
            continue
        raise UnsafeOutputError(out_dir, None, f"the output {how}: writing it could delete or mix with the inputs",
                                "pick an --out folder outside every input")


# Files derived from a dataset folder's own contents, which `socnav stats` / `socnav report` may (re)write
# into it: regenerated at will, so replacing the folder loses nothing.
DERIVED_FILES = ("stats.json", "README.md", "report.html")


def foreign_entries(out_dir: Path, staging: Path, listed: Iterable[str]) -> list[str]:
    """Files (and links) under an output folder that its stage did not write: neither the manifest, nor
    under a path the old manifest lists, nor written again by the new run (`staging`), nor a derived
    file (`DERIVED_FILES`). Replacing the folder would delete them."""
    out_dir, staging = Path(out_dir), Path(staging)
    owned = set(listed) | {"_manifest.json", *DERIVED_FILES}
    found: list[str] = []
    for dirpath, dirnames, filenames in os.walk(out_dir):  # links are not followed
        here = Path(dirpath)
        names = filenames + [d for d in dirnames if (here / d).is_symlink()]
        for name in names:
            rel = (here / name).relative_to(out_dir)
            if owned.intersection([rel.as_posix(), *(q.as_posix() for q in rel.parents)]):
                continue
            if not os.path.lexists(staging / rel):
                found.append(rel.as_posix())
    return sorted(found)


def entry_size(path: Path) -> int:
    """Bytes of a file, or of every file under a folder."""
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def file_problems(root: Path, files: list[dict[str, Any]], *, deep: bool = False) -> list[str]:
    """What is wrong with the files a manifest lists under `root` (empty when all are intact).

    Each entry's `path` must exist with its `bytes` (a folder: the sum over its files); with `deep`,
    also its `sha256` (a folder: `tree_digest`).
    """
    out: list[str] = []
    for f in files:
        p = Path(root) / f["path"]
        if not p.exists():
            out.append(f"{f['path']}: missing")
            continue
        size = entry_size(p)
        if size != f["bytes"]:
            out.append(f"{f['path']}: {size} bytes, the manifest says {f['bytes']}")
        elif deep and (tree_digest(p) if p.is_dir() else sha256_file(p)) != f["sha256"]:
            out.append(f"{f['path']}: sha256 differs from the manifest")
    return out
