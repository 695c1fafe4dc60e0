"""Nothing half-written: the atomic writer, output directories and their manifests.

The faults are injected here in-process (an ``OSError`` from a full disk at each stage of a
write, an exception inside an output directory, two writers racing on one target) and on a
real full disk (a 256 KiB tmpfs, mounted in a user namespace where the machine allows it).
The interrupts of whole commands from outside are in ``test_fault_injection.py``.
"""

from __future__ import annotations

import errno
import json
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from lmpcil import _io
from lmpcil.errors import (
    DataFormatError,
    IncompleteOutputError,
    LmpcilError,
    OutputExistsError,
)


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------------------------------
# single files
# ------------------------------------------------------------------------------------------
def test_atomic_file_writes_and_replaces(tmp_path):
    p = _io.write_json(tmp_path / "sub" / "a.json", {"x": 1.0, "bad": float("nan")})
    assert json.loads(p.read_text()) == {"x": 1.0, "bad": None}
    _io.write_json(p, {"x": 2})
    assert json.loads(p.read_text()) == {"x": 2}
    assert _leftovers(p.parent) == []
    assert oct(p.stat().st_mode & 0o777) != oct(0o600)  # not mkstemp's private mode


def test_temporary_names_are_unique(tmp_path):
    target = tmp_path / "a.json"
    names = set()
    for _ in range(3):
        with _io.atomic_file(target) as fh:
            (tmp,) = _leftovers(tmp_path)  # the temporary file, while it is being written
            names.add(tmp)
            fh.write("{}")
    assert len(names) == 3
    assert all(n.startswith(".a.json.") and n.endswith(".tmp") for n in names)


@pytest.mark.parametrize("stage", ["write", "fsync", "replace"])
def test_a_full_disk_at_any_stage_leaves_the_old_file(tmp_path, monkeypatch, stage):
    target = _io.write_json(tmp_path / "m.json", {"old": True})

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    if stage == "fsync":
        monkeypatch.setattr(_io.os, "fsync", full)
    elif stage == "replace":
        monkeypatch.setattr(_io.os, "replace", full)
    with pytest.raises(OSError, match="No space left"):
        if stage == "write":
            with _io.atomic_file(target) as fh:
                fh.write('{"new": ')
                full()
        else:
            _io.write_json(target, {"new": True})
    assert json.loads(target.read_text()) == {"old": True}
    assert _leftovers(tmp_path) == []


def test_save_figure_and_torch_are_atomic(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from lmpcil.plots import save_figure

    fig = Figure()
    fig.subplots().plot([0, 1], [1, 0])
    save_figure(fig, tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    def broken(self, fh, **kw):
        fh.write(b"\x89PNG half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError):
        save_figure(fig, tmp_path / "g.png")
    assert not (tmp_path / "g.png").exists() and _leftovers(tmp_path) == []
    _io.save_torch({"a": 1}, tmp_path / "c.pt")
    import torch

    assert torch.load(tmp_path / "c.pt", weights_only=True) == {"a": 1}


def test_a_directory_is_not_a_file_target(tmp_path):
    (tmp_path / "evdir").mkdir()
    with pytest.raises(OutputExistsError, match="is a directory"):
        _io.write_json(tmp_path / "evdir", {})
    assert _leftovers(tmp_path) == []  # no 'evdir.tmp' left behind


def _writer(target: str, k: int, n: int, errors) -> None:
    for i in range(n):
        try:
            _io.write_json(target, {"writer": k, "i": i, "pad": "x" * 4000})
        except Exception as exc:  # noqa: BLE001 - counted, the test asserts none
            errors.put(repr(exc))


def test_concurrent_writers_and_readers(tmp_path):
    """Four processes rewrite one file 150 times each while this one reads it: no writer
    fails (today's shared '<name>.tmp' failed 1.5 % of writes) and every read is a whole
    file (today 7 % were empty)."""
    target = tmp_path / "shared.json"
    _io.write_json(target, {"writer": -1, "i": -1, "pad": ""})
    ctx = mp.get_context("spawn")
    errors = ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(str(target), k, 150, errors)) for k in range(4)]
    for p in procs:
        p.start()
    reads = bad = 0
    while any(p.is_alive() for p in procs) or reads < 50:
        try:
            data = json.loads(target.read_text())
            assert set(data) == {"writer", "i", "pad"}
        except (json.JSONDecodeError, AssertionError):
            bad += 1
        reads += 1
    for p in procs:
        p.join()
    errs = []
    while not errors.empty():
        errs.append(errors.get())
    assert errs == [] and bad == 0 and reads >= 50
    assert all(p.exitcode == 0 for p in procs)
    assert _leftovers(tmp_path) == []


# ------------------------------------------------------------------------------------------
# reading text
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "raw, words",
    [
        (b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03", "gzip"),
        ("caf\u00e9,1\n".encode("latin-1"), "latin-1"),
        ("time,s\n".encode("utf-16"), "UTF-16"),
        (b"\x00\x01\x02\xff\xfe\x00", "binary"),
    ],
)
def test_read_text_names_the_file_and_the_encoding(tmp_path, raw, words):
    p = _io.write_bytes(tmp_path / "x.csv", raw)
    with pytest.raises(DataFormatError, match=words) as exc:
        _io.read_text(p, "demo file")
    assert "x.csv" in str(exc.value) and "not UTF-8" in str(exc.value)


def test_read_text_accepts_a_bom(tmp_path):
    p = _io.write_bytes(tmp_path / "x.csv", "\ufefftime,s\n".encode())
    assert _io.read_text(p) == "time,s\n"


# ------------------------------------------------------------------------------------------
# output directories
# ------------------------------------------------------------------------------------------
def test_output_dir_is_complete_or_absent(tmp_path):
    target = tmp_path / "run"
    with _io.output_dir(target, "train") as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".run.partial-")
        _io.write_json(tmp / "a.json", {"a": 1})
        assert not target.exists()  # nothing visible until complete
    m = _io.verify_manifest(target, "train", required=("a.json",))
    assert set(m["files"]) == {"a.json"} and m["kind"] == "train"
    with pytest.raises(RuntimeError, match="boom"), _io.output_dir(tmp_path / "r2", "t") as tmp:
        _io.write_json(tmp / "a.json", {})
        raise RuntimeError("boom")
    assert not (tmp_path / "r2").exists() and _leftovers(tmp_path) == []


def test_an_existing_target_is_refused_unless_overwrite(tmp_path):
    target = tmp_path / "run"
    with _io.output_dir(target, "t") as tmp:
        _io.write_json(tmp / "old.json", {})
    with pytest.raises(OutputExistsError, match="already exists.*--overwrite"):
        _io.check_target(target)  # what every command calls before its work
    # one created while the work ran: the finished output is kept aside, the old one untouched
    with pytest.raises(OutputExistsError, match="another process") as exc:
        with _io.output_dir(target, "t") as tmp:
            _io.write_json(tmp / "late.json", {})
    kept = next(p for p in tmp_path.iterdir() if p.name.endswith(".conflict"))
    assert str(kept) in str(exc.value) and (kept / "late.json").exists()
    shutil.rmtree(kept)
    assert (target / "old.json").exists()
    # overwrite: the old output stays whole until the new one is complete
    with _io.output_dir(target, "t", overwrite=True) as tmp:
        _io.write_json(tmp / "new.json", {})
        assert (target / "old.json").exists()
    assert (target / "new.json").exists() and not (target / "old.json").exists()
    # a failed overwrite keeps the old output
    with pytest.raises(KeyboardInterrupt), _io.output_dir(target, "t", overwrite=True) as tmp:
        raise KeyboardInterrupt
    _io.verify_manifest(target, required=("new.json",))
    assert _leftovers(tmp_path) == []


def test_overwrite_replaces_only_lmpcil_outputs_of_the_right_kind(tmp_path):
    mine = tmp_path / "work"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputExistsError, match="replaces only an lmpcil output"):
        _io.check_target(mine, overwrite=True, kind="dir")
    assert (mine / "thesis.tex").exists()
    (tmp_path / "empty").mkdir()
    _io.check_target(tmp_path / "empty", overwrite=True, kind="dir")  # an empty one is fine
    with pytest.raises(OutputExistsError, match="is a directory; this output is a file"):
        _io.check_target(mine, kind="file")
    f = _io.write_json(tmp_path / "f.json", {})
    with pytest.raises(OutputExistsError, match="is a file; this output is a directory"):
        _io.check_target(f, overwrite=True, kind="dir")


def test_two_writers_racing_on_one_target(tmp_path):
    """Both pass the check on entry; the first to finish wins, the second is told so and its
    complete output is kept under a name the message gives (never mixed in)."""
    target = tmp_path / "out"
    barrier = threading.Barrier(2)
    results: dict[int, object] = {}

    def run(k: int) -> None:
        try:
            with _io.output_dir(target, "lap") as tmp:
                _io.write_json(tmp / "who.json", {"k": k})
                barrier.wait()
                if k == 1:
                    barrier.wait()  # let writer 0 finish first
            results[k] = "ok"
        except OutputExistsError as exc:
            results[k] = str(exc)
        if k == 0:
            barrier.wait()

    threads = [threading.Thread(target=run, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results[0] == "ok" and "another process" in str(results[1])
    assert json.loads((target / "who.json").read_text()) == {"k": 0}
    kept = [p for p in tmp_path.iterdir() if p.name.endswith(".conflict")]
    assert len(kept) == 1 and str(kept[0]) in str(results[1])
    _io.verify_manifest(kept[0])


def test_verify_manifest_refuses_missing_changed_and_foreign(tmp_path):
    target = tmp_path / "run"
    with _io.output_dir(target, "train") as tmp:
        _io.write_json(tmp / "a.json", {"a": 1})
        _io.write_json(tmp / "b.json", {"b": 1})
    _io.write_json(target / "a.json", {"a": 2})
    (target / "b.json").unlink()
    with pytest.raises(IncompleteOutputError) as exc:
        _io.verify_manifest(target)
    assert "a.json (changed" in str(exc.value) and "b.json (missing)" in str(exc.value)
    with pytest.raises(IncompleteOutputError, match="not of `lap`"):
        _io.verify_manifest(target, kind="lap")
    (target / "manifest.json").write_text("{")
    with pytest.raises(IncompleteOutputError, match="not a valid manifest"):
        _io.verify_manifest(target)
    shutil.rmtree(target)
    target.mkdir()
    with pytest.raises(IncompleteOutputError, match="no manifest.json and lacks c.json"):
        _io.verify_manifest(target, required=("c.json",))
    assert issubclass(IncompleteOutputError, LmpcilError)


_FULL_DISK = textwrap.dedent(
    """
    import json, os, sys
    from pathlib import Path
    from lmpcil import _io
    from lmpcil.plots import save_figure
    from matplotlib.figure import Figure
    d = Path(sys.argv[1])
    out = {}
    _io.write_json(d / "small.json", {"ok": True})
    try:
        _io.write_json(d / "small.json", {"pad": "x" * 400000})
    except OSError as exc:
        out["json_errno"] = exc.errno
    out["small"] = json.loads((d / "small.json").read_text())
    fig = Figure(figsize=(40, 40))
    fig.subplots().imshow(__import__("numpy").random.default_rng(0).random((1500, 1500)))
    try:
        with _io.output_dir(d / "run", "lap") as tmp:
            save_figure(fig, tmp / "big.png")
    except OSError as exc:
        out["dir_errno"] = exc.errno
    out["listing"] = sorted(os.listdir(d))
    print(json.dumps(out))
    """
)


def test_a_real_full_disk(tmp_path):
    """A 256 KiB tmpfs (mounted in a user namespace; skipped where the machine forbids it):
    the writes that do not fit fail with ENOSPC and leave nothing but the old file."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) here")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = tmp_path / "full.py"
    script.write_text(_FULL_DISK)
    cmd = f"mount -t tmpfs -o size=256k tmpfs {mnt} && {sys.executable} {script} {mnt}"
    proc = subprocess.run(
        ["unshare", "-rm", "sh", "-c", cmd],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    if proc.returncode != 0 and "mount" in proc.stderr and "Operation not permitted" in proc.stderr:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()[:200]}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["json_errno"] == errno.ENOSPC and out["dir_errno"] == errno.ENOSPC
    assert out["small"] == {"ok": True}
    assert out["listing"] == ["small.json"]  # no temporary file, no partial directory
