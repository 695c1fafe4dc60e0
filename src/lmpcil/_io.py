"""Nothing half-written: every file and output directory of the package, all or nothing.

Single files (JSON, CSV, Markdown, PNG, checkpoints) are written through :func:`atomic_file`:
a temporary file with a unique name in the target's own directory, flushed and ``fsync``-ed,
then renamed over the target with :func:`os.replace` (atomic on POSIX and Windows). A reader
sees the old file or the new one, never a part; concurrent writers never share a temporary
name; a failure (a full disk, an interrupt) removes the temporary file and leaves the target
as it was.

Output directories (a training run, a lap, a reproduction, ...) are built by
:func:`output_dir` under a unique hidden name next to the target, finished with a
``manifest.json`` (every file's size and SHA-256, written last), and renamed into place only
when complete. An existing target is refused unless ``overwrite=True`` (then the old one is
replaced only at the end). :func:`verify_manifest` is what readers call: a directory without a
manifest, or whose files no longer match it, is not accepted.

Text files are read by :func:`read_text` as UTF-8 (a byte-order mark accepted); anything else
is an error naming the file and what the bytes look like.

Nor is the caller's process left changed: :func:`one_thread` runs a block with one torch
thread and restores the thread count and torch's global random state after it.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.resources
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from .errors import DataFormatError, IncompleteOutputError, OutputExistsError

#: The name of the file that completes an output directory (written last).
MANIFEST = "manifest.json"
MANIFEST_FORMAT = "lmpcil-manifest"
MANIFEST_VERSION = 1


def _umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


_FILE_MODE = 0o666 & ~_umask()
_DIR_MODE = 0o777 & ~_umask()


def json_safe(obj):
    """Replace non-finite floats by None so the file is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: not every platform allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_file(path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open ``path`` for writing, all or nothing.

    Yields a file object on a temporary file ``.<name>.<random>.tmp`` in the target's
    directory; when the block ends normally the file is flushed, ``fsync``-ed and renamed over
    ``path``. When the block raises (or the process is interrupted), the temporary file is
    removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or Path
        The target file. Its directory is created if needed.
    mode : {"w", "wb"}
        Text (UTF-8, ``\\n`` line ends) or binary.

    Raises
    ------
    OutputExistsError
        If ``path`` is an existing directory.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_file mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    if path.is_dir():
        raise OutputExistsError(
            f"{path} is a directory; give a file name (for example {path / 'out.json'})"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        kw: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, mode, **kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_json(path, data, indent: int = 2) -> Path:
    """Write ``data`` as strict JSON (non-finite floats as null), atomically."""
    return write_text(path, json.dumps(json_safe(data), indent=indent, allow_nan=False) + "\n")


def save_torch(obj, path) -> Path:
    """``torch.save(obj, path)``, atomically. ``obj`` must be what :func:`load_torch` reads
    back: tensors, numbers, strings, ``None``, and lists, tuples and dicts of them."""
    import torch

    with atomic_file(path, "wb") as fh:
        torch.save(obj, fh)
    return Path(path)


def load_torch(path, what: str = "checkpoint"):
    """Read a file written by :func:`save_torch`, never executing anything it carries.

    ``torch.load(weights_only=True)``: only tensors, numbers, strings, ``None``, lists, tuples
    and dicts are rebuilt; a file that pickles any other object (which loading would have to
    call, and which may run any command) is refused before anything of it runs.

    Raises
    ------
    DataFormatError
        Naming the file: refused (it carries other objects: the unpickler's first complaint is
        quoted), or not a torch file at all.
    """
    import pickle

    import torch

    p = Path(path)
    try:
        return torch.load(p, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as exc:
        first = next((ln.strip() for ln in str(exc).splitlines() if "GLOBAL" in ln), "")
        if not first:  # not a pickle of objects at all: bytes that are no torch file
            raise DataFormatError(
                f"{str(p)!r} is not an lmpcil {what}: not a torch file (it cannot be unpickled)"
            ) from None
        raise DataFormatError(
            f"{what} {str(p)!r} is refused: it carries objects other than tensors, numbers, "
            "strings, lists and dicts, which loading would have to execute (nothing of it was "
            f"run; {first}). An lmpcil {what} holds only those: write it again with lmpcil, "
            "and never load such a file from a source you do not trust"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, TypeError, AttributeError) as exc:
        raise DataFormatError(
            f"{str(p)!r} is not an lmpcil {what}: not a torch file "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None


# ============================================================================================
# the process left as it was found
# ============================================================================================
@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """One torch thread for the block, and the process left as it was found.

    The package's loops are small scalar tensor operations, which more threads only slow
    down. On exit, normal or by an exception, the caller's torch thread count is restored,
    and so is torch's global random state (which the training seeds with
    ``torch.manual_seed``): a caller's ``torch.rand`` after the block draws what it would
    have drawn without it. Nested blocks restore in turn.

    Every library function that runs with one thread uses this (the command line, which owns
    its process, sets the thread count once). Also a decorator: ``@one_thread()``.
    """
    import torch

    threads = torch.get_num_threads()
    rng = torch.get_rng_state()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.set_rng_state(rng)


# ============================================================================================
# reading text
# ============================================================================================
def _what_bytes(raw: bytes) -> str:
    """A guess at what non-UTF-8 bytes are, for the error message."""
    if raw[:2] == b"\x1f\x8b":
        return "gzip-compressed data (decompress it first)"
    if raw[:4] == b"PK\x03\x04":
        return "a zip archive (extract it first)"
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return "UTF-16 text (save it as UTF-8)"
    if b"\x00" in raw[:4096]:
        return "binary data"
    return "text in another encoding, e.g. latin-1 or cp1252 (save it as UTF-8)"


def read_text(path, what: str = "file") -> str:
    """Read a text file as UTF-8, a leading byte-order mark removed.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file is, for the messages (``"track file"``, ``"demo file"``).

    Raises
    ------
    DataFormatError
        If the bytes are not UTF-8, naming the file, the offset of the first bad byte and what
        the content looks like (gzip, UTF-16, latin-1 text, binary).
    """
    p = Path(path)
    raw = p.read_bytes()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataFormatError(
            f"{what} {str(p)!r} is not UTF-8 text: byte 0x{raw[exc.start]:02x} at offset "
            f"{exc.start} cannot be decoded; it looks like {_what_bytes(raw)}"
        ) from None


# ============================================================================================
# output directories
# ============================================================================================
def check_target(path, overwrite: bool = False, kind: str = "any") -> Path:
    """Refuse an output ``path`` that exists, unless ``overwrite``; called before any work is
    done, so a long job does not end in a refusal.

    Parameters
    ----------
    path : str or Path
        The output.
    overwrite : bool
        Accept an existing output, to be replaced once the new one is complete. Only an
        lmpcil output is ever replaced: a file, an empty directory or a directory completed
        by a ``manifest.json``; any other directory is refused (it may hold the user's work).
    kind : {"file", "dir", "any"}
        What the output is: a file output refuses a directory (and a directory output a
        file) whatever ``overwrite`` says.

    Raises
    ------
    OutputExistsError
        Naming the path, and how to replace it.
    """
    path = Path(path)
    check_writable(path)
    if kind == "file" and path.is_dir():
        raise OutputExistsError(
            f"{str(path)!r} is a directory; this output is a file: give a file name (for "
            f"example {str(path / 'out.json')!r})"
        )
    if kind == "dir" and path.exists() and not path.is_dir():
        raise OutputExistsError(
            f"{str(path)!r} is a file; this output is a directory: give another --out"
        )
    if not (path.exists() or path.is_symlink()):
        return path
    what = "directory" if path.is_dir() else "file"
    if not overwrite:
        raise OutputExistsError(
            f"output {what} {str(path)!r} already exists; give another --out, or --overwrite "
            "to replace it (the old one is replaced only once the new one is complete)"
        )
    if path.is_dir() and any(path.iterdir()) and not (path / MANIFEST).is_file():
        raise OutputExistsError(
            f"--overwrite replaces only an lmpcil output (a directory completed by a "
            f"{MANIFEST}), and {str(path)!r} is not one: it may hold other work. Remove it "
            "yourself, or give another --out"
        )
    return path


def check_writable(path) -> Path:
    """Refuse an output ``path`` that cannot be written, before any work: one under a file
    (``out.json/run``), or in a directory where nothing can be created (read-only, ``/proc``).
    The nearest existing folder above ``path`` is probed with a temporary directory, removed at
    once; nothing is left behind.

    Raises
    ------
    OutputExistsError
        When a parent of ``path`` is a file.
    InvalidInputError
        When nothing can be created where ``path`` would be.
    """
    from .errors import InvalidInputError

    path = Path(path)
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputExistsError(
            f"output {str(path)!r} cannot be written: {str(parent)!r} above it is a file, not a "
            "directory; give an --out in a directory"
        )
    try:
        probe = tempfile.mkdtemp(dir=parent, prefix=".lmpcil-write-check-")
    except OSError as exc:
        raise InvalidInputError(
            f"output {str(path)!r} cannot be written: nothing can be created in "
            f"{str(parent)!r} ({exc.strerror or type(exc).__name__}); give an --out in a "
            "writable directory (checked before any work)"
        ) from None
    os.rmdir(probe)
    return path


def _package_version() -> str:
    """This lmpcil's version. The package is imported whenever this module is (its __init__
    runs first): read from there rather than importing upward."""
    return getattr(sys.modules.get(__package__ or "lmpcil"), "__version__", "unknown")


def _version_tuple(text) -> tuple[int, int] | None:
    import re

    m = re.match(r"^(\d+)\.(\d+)", text) if isinstance(text, str) else None
    return (int(m.group(1)), int(m.group(2))) if m else None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _listing(directory: Path) -> list[Path]:
    return sorted(
        p
        for p in directory.rglob("*")
        if p.is_file() and p.relative_to(directory) != Path(MANIFEST)
    )


def write_manifest(directory, kind: str, extra: dict | None = None, stamp: bool = True) -> Path:
    """Write ``manifest.json`` into ``directory``: every file's size and SHA-256, last; with
    ``stamp``, also the time it was written (without, the manifest of the same files is the
    same bytes: for outputs that must be reproducible byte for byte)."""
    version = _package_version()
    directory = Path(directory)
    files = {
        p.relative_to(directory).as_posix(): {"bytes": p.stat().st_size, "sha256": _sha256(p)}
        for p in _listing(directory)
    }
    manifest = {
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "kind": kind,
        "lmpcil": version,
        **({"created": time.strftime("%Y-%m-%dT%H:%M:%S%z")} if stamp else {}),
        **(extra or {}),
        "files": files,
    }
    return write_json(directory / MANIFEST, manifest)


def verify_manifest(directory, kind: str | None = None, required: tuple[str, ...] = ()) -> dict:
    """Check that ``directory`` is a complete output: its manifest exists and every file it
    lists is there with the recorded size and checksum, and the ``required`` files are listed.

    Returns
    -------
    dict
        The manifest.

    Raises
    ------
    IncompleteOutputError
        Naming the directory and what is missing or changed.
    """
    directory = Path(directory)
    mpath = directory / MANIFEST
    if not mpath.is_file():
        missing = [r for r in required if not (directory / r).is_file()]
        lacks = f" and lacks {', '.join(missing)}" if missing else ""
        raise IncompleteOutputError(
            f"{str(directory)!r} has no {MANIFEST}{lacks}: it is not a complete lmpcil output "
            "(an interrupted run, or one written before lmpcil 0.7); run it again"
        )
    try:
        manifest = json.loads(read_text(mpath, "manifest"))
        files = manifest["files"]
        if manifest.get("format") != MANIFEST_FORMAT or not isinstance(files, dict):
            raise ValueError("not an lmpcil manifest")
    except (ValueError, KeyError, TypeError, DataFormatError) as exc:
        raise IncompleteOutputError(f"{str(mpath)!r} is not a valid manifest ({exc})") from None
    mine = _package_version()
    version = manifest.get("version")
    if (
        isinstance(version, bool)
        or not isinstance(version, int)
        or not (1 <= version <= MANIFEST_VERSION)
    ):
        raise DataFormatError(
            f"{str(mpath)!r} is a manifest of version {version!r}, written by lmpcil "
            f"{manifest.get('lmpcil')!r}; this lmpcil ({mine}) reads manifest versions 1 to "
            f"{MANIFEST_VERSION}: read it with the lmpcil that wrote it, or run it again"
        )
    written, ours = _version_tuple(manifest.get("lmpcil")), _version_tuple(mine)
    if written is None or (ours is not None and written > ours):
        raise DataFormatError(
            f"{str(directory)!r} was written by lmpcil {manifest.get('lmpcil')!r}, "
            + ("not a version number" if written is None else f"newer than this lmpcil ({mine})")
            + ": read it with the lmpcil that wrote it (pip install 'lmpcil=="
            + f"{manifest.get('lmpcil')}'), or run it again with this one"
        )
    if kind is not None and manifest.get("kind") != kind:
        raise IncompleteOutputError(
            f"{str(directory)!r} is the output of `{manifest.get('kind')}`, not of `{kind}`"
        )
    missing = [r for r in required if r not in files]
    problems = [f"{r} (not in the manifest)" for r in missing]
    for rel, rec in files.items():
        p = directory / rel
        if not p.is_file():
            problems.append(f"{rel} (missing)")
        elif p.stat().st_size != rec.get("bytes") or _sha256(p) != rec.get("sha256"):
            problems.append(f"{rel} (changed since it was written)")
    if problems:
        raise IncompleteOutputError(
            f"{str(directory)!r} does not match its {MANIFEST}: {', '.join(problems)}; run it again"
        )
    return manifest


@contextlib.contextmanager
def output_dir(
    target, kind: str, overwrite: bool = False, extra: dict | None = None, stamp: bool = True
):
    """Build an output directory all or nothing.

    Yields a fresh hidden directory ``.<name>.partial-<random>`` next to ``target``; write
    everything there. When the block ends normally, :func:`write_manifest` completes it and it
    is renamed to ``target`` (an existing ``target`` is moved aside first and removed after,
    when ``overwrite``). When the block raises, the partial directory is removed and
    ``target`` is untouched. A process killed outright leaves only the hidden partial
    directory, which no reader takes for an output.

    Callers refuse an existing target with :func:`check_target` before their work starts;
    this function checks again only at the rename, so that work done meanwhile is never lost.

    Raises
    ------
    OutputExistsError
        If ``target`` exists at the rename and not ``overwrite`` (another process wrote it
        meanwhile): the finished output is then kept under a name the message gives.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.partial-"))
    os.chmod(tmp, _DIR_MODE)
    try:
        yield tmp
        write_manifest(tmp, kind, extra, stamp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _move_into_place(tmp, target, overwrite)


class _Taken(Exception):
    """The target exists at the rename (another writer)."""


def _move_into_place(tmp: Path, target: Path, overwrite: bool) -> None:
    """Rename the complete ``tmp`` to ``target``. With ``overwrite`` an existing lmpcil output
    is moved aside first and removed after; on any failure (or an interrupt) it is put back
    where the target is free, so the old output is never lost before the new one is in."""
    old: Path | None = None
    try:
        if target.exists() or target.is_symlink():
            if not overwrite:
                raise _Taken
            check_target(target, overwrite=True, kind="dir")
            old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old-"))
            os.replace(target, old / "previous")
        if target.exists() or target.is_symlink():
            raise _Taken
        os.rename(tmp, target)  # fails if another writer created a non-empty target meanwhile
    except BaseException as exc:
        if old is not None and (old / "previous").exists() and not target.exists():
            os.replace(old / "previous", target)  # the old output back in place
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        taken = isinstance(exc, _Taken) or (isinstance(exc, OSError) and target.exists())
        if taken and tmp.exists() and not isinstance(exc, OutputExistsError):
            kept = target.with_name(f"{target.name}.{os.getpid()}.conflict")
            os.rename(tmp, kept)
            raise OutputExistsError(
                f"output {str(target)!r} was written by another process meanwhile; this "
                f"run's complete output is kept as {str(kept)!r}"
            ) from None
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(target.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def shipped(*parts: str) -> Path:
    """The path of a file or folder shipped inside the package (``lmpcil/data/...``): the track
    and the demonstrations, read with :mod:`importlib.resources`, so an installed wheel finds
    them as an editable checkout does (the repository's top-level ``data`` links to them)."""
    return Path(str(importlib.resources.files("lmpcil").joinpath("data", *parts)))
