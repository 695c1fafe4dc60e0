"""A run's checkpoint is data, never code: loading it executes nothing it carries
(``torch.load(weights_only=True)``), and a checkpoint that is not exactly what ``lmpcil train``
wrote for its experiment (a payload, another policy's name, a config without a field, a manifest
of a newer lmpcil, ...) is refused with an error that says what is wrong, before any
evaluation. A property-based suite perturbs a genuine checkpoint at random (its structure and
its bytes, the manifest rewritten to match as an attacker would) and checks that each result is
refused with a clear error or loads as what the file says: the original's weights, and only
through a manifest that matches the bytes."""

from __future__ import annotations

import json
import os
import shutil

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lmpcil import _io
from lmpcil.cli import main
from lmpcil.errors import DataFormatError, IncompleteOutputError, InvalidInputError, LmpcilError
from lmpcil.studies.runs import load_run

SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow,
                HealthCheck.function_scoped_fixture])  # fmt: skip
N_PERTURB = 200


@pytest.fixture(scope="module")
def run(bc_run):
    return bc_run  # the suite's one trained run (conftest)


def _copy(run, dst):
    shutil.copytree(run, dst)
    return dst


def _rewrite(run_dir, ck=None, config=None):
    """Replace the checkpoint (and config.json) and re-sign the manifest, as whoever hands
    over a run can."""
    if ck is not None:
        torch.save(ck, run_dir / "checkpoint.pt")
    if config is not None:
        (run_dir / "config.json").write_text(json.dumps(config))
    (run_dir / "manifest.json").unlink()
    _io.write_manifest(run_dir, "train")


class _Payload:
    """A pickled object whose unpickling runs a shell command."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_checkpoint_with_a_pickle_payload_is_refused_and_runs_nothing(run, tmp_path, capsys):
    bad = _copy(run, tmp_path / "run")
    marker = tmp_path / "PWNED"
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    ck["extra"] = _Payload(marker)
    _rewrite(bad, ck=ck)  # the manifest matches: it does not vouch for the content
    rc = main(["evaluate", "--run", str(bad), "--laps", "10", "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "is refused" in err and "nothing of it was run" in err
    assert "Traceback" not in err
    assert not marker.exists()  # the command never ran
    assert not (tmp_path / "e.json").exists()
    with pytest.raises(DataFormatError, match="which loading would have to execute"):
        _io.load_torch(bad / "checkpoint.pt")
    assert not marker.exists()


def test_a_genuine_checkpoint_loads_with_weights_only(run, track):
    ck = torch.load(run / "checkpoint.pt", weights_only=True)  # raises if anything else
    assert ck["experiment"] == "bc" and set(ck) == {"experiment", "state_dict", "config"}
    policy, cfg = load_run(run, track)
    for k, v in policy.state_dict().items():
        assert torch.equal(v, ck["state_dict"][k])
    assert cfg == ck["config"]


def test_another_policys_experiment_name_is_refused(run, tmp_path, track):
    bad = _copy(run, tmp_path / "run")
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    ck["experiment"] = "d1-static"
    ck["config"]["experiment"] = "d1-static"
    cfg = json.loads((run / "config.json").read_text())
    cfg["experiment"] = "d1-static"
    _rewrite(bad, ck=ck, config=cfg)
    with pytest.raises(InvalidInputError, match="weights are not those of experiment 'd1-static'"):
        load_run(bad, track)
    ck["experiment"] = "bc"  # the checkpoint and its config disagree
    _rewrite(bad, ck=ck)
    with pytest.raises(InvalidInputError, match="experiment 'bc' is not its config's 'd1-static'"):
        load_run(bad, track)


def test_a_config_without_data_is_refused(run, tmp_path, track, capsys):
    bad = _copy(run, tmp_path / "run")
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    del ck["config"]["data"]
    _rewrite(bad, ck=ck)
    with pytest.raises(InvalidInputError, match="the run's config has no 'data'"):
        load_run(bad, track)
    rc = main(["evaluate", "--run", str(bad), "--laps", "10", "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "has no 'data'" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("version", 99, "manifest of version 99"),
        ("version", "1", "manifest of version '1'"),
        ("lmpcil", "99.0.0", "newer than this lmpcil"),
        ("lmpcil", "banana", "not a version number"),
    ],
)
def test_a_manifest_of_a_newer_lmpcil_is_refused(run, tmp_path, track, field, value, match):
    bad = _copy(run, tmp_path / "run")
    m = json.loads((bad / "manifest.json").read_text())
    m[field] = value
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DataFormatError, match=match):
        load_run(bad, track)


def test_train_refuses_an_unwritable_out_before_training(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "file" / "run", "/proc/lmpcil-x"):
        rc = main(["train", "--experiment", "bc", "--quick", "--out", str(out), "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2 and "cannot be written" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # no probe left behind
    if os.geteuid() != 0:  # root writes anywhere; elsewhere a read-only directory is refused
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(InvalidInputError, match="nothing can be created"):
            _io.check_target(ro / "run", kind="dir")


# ----------------------------------------------------------------------------------------------
# random perturbations of a genuine checkpoint
# ----------------------------------------------------------------------------------------------
_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=4),
    st.lists(st.integers(0, 3), max_size=3), st.just({}),
    st.just(torch.zeros(2)), st.just(torch.full((3,), float("nan"), dtype=torch.float64)),
)  # fmt: skip


@st.composite
def _perturbation(draw):
    """(description, function editing a loaded checkpoint dict in place or returning bytes)."""
    kind = draw(st.sampled_from(["top", "config", "settings", "weight", "bytes", "noop"]))
    if kind == "top":
        key = draw(st.sampled_from(["experiment", "state_dict", "config", "other"]))
        if draw(st.booleans()):
            return f"delete {key}", lambda ck, key=key: ck.pop(key, None)
        value = draw(st.one_of(_VALUES, st.sampled_from(["d1-static", "d2-indirect", "nope"])))
        return f"set {key}={value!r}", lambda ck, key=key, value=value: ck.__setitem__(key, value)
    if kind == "config":
        key = draw(st.sampled_from(["experiment", "data", "train_laps", "val_laps", "settings",
                                    "lane_width_m"]))  # fmt: skip
        if draw(st.booleans()):
            return f"delete config.{key}", lambda ck, key=key: ck["config"].pop(key, None)
        value = draw(_VALUES)
        return f"config.{key}={value!r}", lambda ck, key=key, value=value: ck["config"].__setitem__(
            key, value
        )
    if kind == "settings":
        key = draw(st.sampled_from(["epochs", "seed", "no_such_setting"]))
        value = draw(_VALUES)

        def edit(ck, key=key, value=value):
            ck["config"]["settings"][key] = value

        return f"settings.{key}={value!r}", edit
    if kind == "weight":
        how = draw(st.sampled_from(["nan", "shape", "dtype", "drop", "extra", "not-a-tensor"]))

        def edit(ck, how=how):
            sd = ck["state_dict"]
            key = sorted(sd)[0]
            if how == "nan":
                sd[key] = sd[key].clone().fill_(float("nan"))
            elif how == "shape":
                sd[key] = sd[key].reshape(-1)[:-1].clone()
            elif how == "dtype":
                sd[key] = sd[key].float()
            elif how == "drop":
                del sd[key]
            elif how == "extra":
                sd["bogus.weight"] = torch.zeros(1, dtype=torch.float64)
            else:
                sd[key] = sd[key].tolist()

        return f"weight {how}", edit
    if kind == "bytes":
        pos = draw(st.floats(0.0, 1.0))
        cut = draw(st.booleans())
        return f"bytes {'cut' if cut else 'flip'} at {pos:.3f}", ("bytes", pos, cut)
    return "noop", lambda ck: None


@settings(max_examples=N_PERTURB, **SETTINGS)
@given(p=_perturbation(), resign=st.booleans())
def test_random_perturbations_are_refused_or_load_as_the_original(run, tmp_path_factory, track,
                                                                  p, resign):  # fmt: skip
    desc, edit = p
    bad = _copy(run, tmp_path_factory.mktemp("p") / "run")
    ck = None
    if isinstance(edit, tuple):
        raw = bytearray((run / "checkpoint.pt").read_bytes())
        i = min(int(edit[1] * len(raw)), len(raw) - 1)
        raw = raw[:i] if edit[2] else raw[:i] + bytes([raw[i] ^ 0xFF]) + raw[i + 1 :]
        (bad / "checkpoint.pt").write_bytes(bytes(raw))
        if resign:
            _rewrite(bad)
    else:
        ck = torch.load(run / "checkpoint.pt", weights_only=True)
        edit(ck)
        if resign:
            _rewrite(bad, ck=ck)
        else:
            torch.save(ck, bad / "checkpoint.pt")
    original = torch.load(run / "checkpoint.pt", weights_only=True)
    same_bytes = (bad / "checkpoint.pt").read_bytes() == (run / "checkpoint.pt").read_bytes()
    try:
        policy, cfg = load_run(bad, track)
    except (InvalidInputError, DataFormatError, IncompleteOutputError) as exc:
        msg = str(exc)
        assert "checkpoint" in msg or "manifest" in msg, (desc, msg)
        assert "Traceback" not in msg
        return
    except LmpcilError as exc:  # pragma: no cover - any other project error is a finding
        raise AssertionError(f"{desc}: {type(exc).__name__}: {exc}") from exc
    # accepted: only through a manifest that matches the bytes, and then exactly what the file
    # holds (an edit of the structure, or of a weight's kind, is refused above; a flipped byte
    # inside a weight's data, re-signed, is another valid checkpoint, loaded as it is)
    assert same_bytes or resign, desc
    held = torch.load(bad / "checkpoint.pt", weights_only=True)
    assert cfg == held["config"], desc
    assert ck is None or cfg == ck["config"], desc
    for k, v in policy.state_dict().items():
        assert torch.equal(v, held["state_dict"][k]), desc
        if ck is not None:  # a structural edit that was accepted left the weights alone
            assert torch.equal(v, original["state_dict"][k]), desc
