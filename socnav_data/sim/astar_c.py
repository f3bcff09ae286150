"""The compiled grid A* (`_astar.c`): built once with the system C compiler, loaded through ctypes.

Where no compiler is available `load()` returns None and `GridPlanner` falls back to its scipy
backend (slower, same paths).

A shared library is code: loading it runs it. So the cache is not trusted by its file names alone.

1. **A private directory.** The library is cached in `$XDG_CACHE_HOME/socnav-data` (default
   `~/.cache/socnav-data`), created mode 0700. It is used only if it is a real directory (not a
   symlink), owned by the current user and writable by no one else (no group or other write bit).
   Otherwise nothing in it is read or written: the library is built into a fresh private temporary
   directory (`mkdtemp`: 0700, ours) for this process and loaded from there, with a warning that
   says how to fix the cache directory.
2. **A recorded digest.** The file is `_astar-<hash of the source and compiler command>.so` with a
   sidecar `<name>.sha256` holding the sha256 of the library's bytes, written when it was built (the
   build goes into a private temporary folder inside the cache, is renamed into place, and the
   sidecar follows by rename too). Before loading, the library is opened without following
   symlinks, `fstat`ed (a regular file, owned by the current user, writable by no one else) and
   hashed through that same descriptor; the sidecar is checked the same way, and the digests must
   agree. A planted, another user's, stale, half-written or sidecar-less file is never loaded: it is
   rebuilt and replaced.
3. **Load what was checked.** The verified descriptor itself is given to `dlopen` (as
   `/proc/self/fd/N`, kept open), so the bytes loaded are the bytes hashed even if the name is
   swapped between the check and the load. Without `/proc` (macOS) the checked path is loaded.

Why a sidecar rather than rebuilding to a temporary name and comparing: compilers do not promise
byte-identical output, and a compile on every start costs what the cache saves. The sidecar catches
corrupt, partial and tampered files; the owner and mode checks keep other users out (only the owner
or root can write the directory, the library or the sidecar, and both could edit the source too).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shlex
import shutil
import stat
import subprocess
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name("_astar.c")
CFLAGS = ("-O2", "-shared", "-fPIC")


class Untrusted(Exception):
    """A cached file or folder that must not be loaded or used; the message says why."""


def _uid() -> int:
    return os.geteuid()


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME", "")
    # The XDG spec: a relative value is invalid and must be ignored.
    root = Path(base) if base and os.path.isabs(base) else Path.home() / ".cache"
    return root / "socnav-data"


def _compiler() -> list[str] | None:
    cc = shlex.split(os.environ.get("CC", "")) or [shutil.which("cc") or shutil.which("gcc") or ""]
    return cc if cc[0] else None


def library_name(cc: list[str]) -> str:
    """The cached file's name: a hash of the source and the compile command (either change rebuilds)."""
    key = hashlib.sha256(SOURCE.read_bytes() + b"\0" + "\0".join([*cc, *CFLAGS]).encode())
    return f"_astar-{key.hexdigest()[:16]}.so"


def distrust(st: os.stat_result, what: str, want_dir: bool) -> str | None:
    """Why a file or folder with this `lstat`/`fstat` must not be trusted, or None when it may be."""
    kind_ok = stat.S_ISDIR(st.st_mode) if want_dir else stat.S_ISREG(st.st_mode)
    if not kind_ok:
        return f"{what} is not a {'directory' if want_dir else 'regular file'} (a symlink or something else)"
    if st.st_uid != _uid():
        return f"{what} is owned by uid {st.st_uid}, not by the current user (uid {_uid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{what} is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def private_dir(path: Path) -> Path:
    """`path`, created 0700 if missing; `Untrusted` unless it is a directory of ours no one else can write."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    why = distrust(os.lstat(path), str(path), want_dir=True)
    if why:
        raise Untrusted(why)
    return path


def _open_checked(path: Path) -> int:
    """A read-only descriptor of `path` (symlinks not followed), `Untrusted` unless ours and private."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise
    except OSError as exc:  # ELOOP: a symlink
        raise Untrusted(f"{path} cannot be opened safely ({exc.strerror})") from exc
    why = distrust(os.fstat(fd), str(path), want_dir=False)
    if why:
        os.close(fd)
        raise Untrusted(why)
    return fd


def _sha256_fd(fd: int) -> str:
    h = hashlib.sha256()
    os.lseek(fd, 0, os.SEEK_SET)
    while block := os.read(fd, 1 << 20):
        h.update(block)
    return h.hexdigest()


def _dlopen(fd: int, path: Path) -> ctypes.CDLL:
    """Load the library behind a checked descriptor: the very bytes hashed.

    The descriptor stays open for the life of the process: glibc finds an already loaded library by
    its name first, so a `/proc/self/fd/N` name must never be reused for another file."""
    via = f"/proc/self/fd/{fd}"
    if not os.path.exists(via):
        os.close(fd)
        return ctypes.CDLL(str(path))
    try:
        return ctypes.CDLL(via)
    except OSError:
        os.close(fd)
        raise


def _load_cached(directory: Path, name: str) -> ctypes.CDLL | None:
    """The cached library if it and its sidecar pass every check; None (after a log line) otherwise."""
    lib_path, side = directory / name, directory / f"{name}.sha256"
    try:
        fd_side = _open_checked(side)
        try:
            recorded = os.read(fd_side, 256).decode("ascii", "replace").strip()
        finally:
            os.close(fd_side)
        fd = _open_checked(lib_path)
    except FileNotFoundError:
        log.debug("grid A*: no cached %s yet: building it", name)
        return None
    except Untrusted as why:
        log.warning("grid A*: not loading the cached library (%s): rebuilding it", why)
        return None
    digest = _sha256_fd(fd)
    if digest != recorded:
        os.close(fd)
        log.warning("grid A*: %s does not match the sha256 recorded when it was built: rebuilding it", lib_path)
        return None
    return _dlopen(fd, lib_path)


def _compile(cc: list[str], directory: Path, name: str, keep: bool) -> ctypes.CDLL | None:
    """Compile into a private temporary folder in `directory`, load the checked result; with `keep`,
    rename it into place and record its digest in the sidecar."""
    with tempfile.TemporaryDirectory(dir=directory, prefix=".build-") as tmp:  # 0700, ours
        tmp_so = Path(tmp) / name
        res = subprocess.run([*cc, *CFLAGS, "-o", str(tmp_so), str(SOURCE), "-lm"],
                             capture_output=True, text=True, check=False)
        if res.returncode != 0:
            log.warning("compiling %s failed (%s): grid A* uses its scipy backend", SOURCE.name, res.stderr.strip()[:300])
            return None
        os.chmod(tmp_so, 0o500)  # the linker's mode follows the umask: group-writable under umask 002
        fd = _open_checked(tmp_so)
        digest = _sha256_fd(fd)
        if keep:
            side_tmp = Path(tmp) / f"{name}.sha256"
            side_tmp.write_text(digest + "\n")
            os.chmod(side_tmp, 0o600)
            # Library first, sidecar last: a reader in between sees a mismatch and rebuilds, never
            # loads bytes that no sidecar vouches for.
            os.replace(tmp_so, directory / name)
            os.replace(side_tmp, directory / f"{name}.sha256")
        return _dlopen(fd, directory / name if keep else tmp_so)


@cache
def load() -> ctypes.CDLL | None:
    """The compiled library, building it on first use; None (and a warning) when it cannot be built."""
    try:
        return _build_and_load()
    except (OSError, Untrusted) as exc:  # no compiler binary, unwritable cache, a library that does not load
        log.warning("grid A*: the C backend is unavailable (%s); using the scipy backend", exc)
        return None


def _build_and_load() -> ctypes.CDLL | None:
    """The library from the private cache (checked as the module docstring says), built when needed."""
    cc = _compiler()
    if cc is None:
        log.warning("no C compiler: grid A* uses its scipy backend (apt-get install gcc for the fast one)")
        return None
    name = library_name(cc)
    try:
        directory = private_dir(_cache_dir())
    except (Untrusted, OSError) as why:
        log.warning("grid A*: not using the cache folder (%s); building into a private temporary folder for "
                    "this process (fix: chmod 700 the folder, or remove it, or set XDG_CACHE_HOME)", why)
        with tempfile.TemporaryDirectory(prefix="socnav-astar-") as tmp:  # loaded libraries outlive their file
            lib = _compile(cc, Path(tmp), name, keep=False)
    else:
        lib = _load_cached(directory, name) or _compile(cc, directory, name, keep=True)
    if lib is None:
        return None
    lib.astar.restype = ctypes.c_int64
    lib.astar.argtypes = [
        np.ctypeslib.ndpointer(np.uint8, flags="C_CONTIGUOUS"), ctypes.c_int32, ctypes.c_int32,
        ctypes.c_void_p, ctypes.c_int32, ctypes.c_int32,
        np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS"), ctypes.c_int64,
        ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64),
        np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS"), np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS"),
        np.ctypeslib.ndpointer(np.uint32, flags="C_CONTIGUOUS"), ctypes.c_uint32,
    ]
    return lib


class Workspace:
    """The per-planner arrays the C search reuses across queries (about 16 bytes a cell)."""

    def __init__(self, shape: tuple[int, int]) -> None:
        n = shape[0] * shape[1]
        self.dist = np.empty(n, dtype=np.float64)
        self.pred = np.empty(n, dtype=np.int32)
        self.seen = np.zeros(n, dtype=np.uint32)
        self.gen = 1

    def next_gen(self) -> int:
        """A fresh generation for a query (two values: reached, settled); clears `seen` on wrap-around."""
        self.gen += 2
        if self.gen >= 2**32 - 2:
            self.seen[:] = 0
            self.gen = 1
        return self.gen


def astar(lib: ctypes.CDLL, passable: np.ndarray, factor: np.ndarray | None, s: int, g: int,
          ws: Workspace) -> tuple[np.ndarray | None, float, int]:
    """(nodes start to goal, or None when there is no path; cost; nodes settled) for flat cell indices."""
    h, w = passable.shape
    out = np.empty(max(16, 4 * (h + w)), dtype=np.int32)
    cost, expanded = ctypes.c_double(), ctypes.c_int64()
    fptr = factor.ctypes.data if factor is not None else None
    while True:
        n = lib.astar(passable, h, w, fptr, s, g, out, out.size, ctypes.byref(cost), ctypes.byref(expanded),
                      ws.dist, ws.pred, ws.seen, ws.next_gen())
        if n == -1:  # a winding path longer than the buffer: grow it and search again
            out = np.empty(min(out.size * 4, h * w), dtype=np.int32)
            continue
        if n == -2:
            raise MemoryError("grid A*: out of memory")
        break
    if n == 0:
        return None, float("inf"), int(expanded.value)
    return out[:n][::-1].copy(), float(cost.value), int(expanded.value)
