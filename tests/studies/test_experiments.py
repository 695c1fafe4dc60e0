"""The experiment registry (``lmpcil.studies.experiments``): every table of experiments is
derived from it, every experiment is reachable from the command line and named in the
report, and a record added to a copy of the registry reaches every derived table."""

from __future__ import annotations

import argparse
from dataclasses import replace

import pytest

from lmpcil import cli
from lmpcil.errors import InvalidInputError, UnknownOptionError
from lmpcil.human import dataset_dir
from lmpcil.learning import MLPPolicy, MPCPolicyNet
from lmpcil.studies import experiments as X
from lmpcil.studies import report, reproduction, settings, training
from lmpcil.studies.evaluation import learned_values
from lmpcil.vehicle import VehicleParams


def _train_choices() -> list[str]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    action = next(a for a in sub.choices["train"]._actions if a.dest == "experiment")
    return list(action.choices)


def test_every_experiment_is_reachable_from_the_command_line():
    assert _train_choices() == list(X.EXPERIMENTS)
    assert cli._POLICY_KEY == {n: e.train_key for n, e in X.EXPERIMENTS.items()}
    for name in X.EXPERIMENTS:  # argparse accepts it and maps it to a metrics key
        args = cli.build_parser().parse_args(["train", "--experiment", name, "--out", "r"])
        assert args.experiment == name and cli._POLICY_KEY[args.experiment]
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["train", "--experiment", "d3-static", "--out", "r"])


def test_every_experiment_is_named_in_the_report():
    for e in X.EXPERIMENTS.values():
        assert report._NAMES[e.results_key] == e.label
        assert report._GEN_NAMES[e.results_key] == e.label
        if e.sl_key is not None:
            assert report._NAMES[e.sl_key] == e.sl_label
    assert report._NAMES["human"] == "human"


def test_the_derived_tables_agree_with_the_registry():
    reg = X.EXPERIMENTS
    assert settings.EXPERIMENTS == tuple(reg)
    assert training.SL_TARGET == {n: e.sl_target for n, e in reg.items() if e.sl_target}
    assert set(training.INDIRECT) == {n for n, e in reg.items() if e.sl_target}
    assert reproduction.REPRO_RUNS == {e.results_key: (n, e.dataset) for n, e in reg.items()}
    assert list(reproduction.REPRO_RUNS) == [e.results_key for e in reg.values()]
    assert reproduction.SL_STARTS == {e.results_key: e.sl_key for e in reg.values() if e.sl_key}
    s, q = settings.ExperimentSettings(), settings.ExperimentSettings.quick()
    for n, e in reg.items():
        for st in (s, q):
            assert st.base_lr(n) == getattr(st, X.LR_KINDS[e.lr]) == st.base_lr(e)


def test_the_tables_keep_their_values():
    """The values the tables held before the registry (the results' keys, rates and order of
    the reproduction must not move)."""
    assert reproduction.REPRO_RUNS == {
        "mpc_bco": ("d1-static", "D1"),
        "bco": ("bco", "D1"),
        "bc": ("bc", "D1"),
        "bc_bco": ("bc-bco", "D1"),
        "d2_mpc_bco": ("d2-indirect", "D2"),
        "mpc_bco_context": ("d1-indirect", "D1"),
        # D2's networks (issue 35), after the runs that were there before
        "d2_bc": ("d2-bc", "D2"),
        "d2_bc_bco": ("d2-bc-bco", "D2"),
    }
    assert list(reproduction.REPRO_RUNS) == [
        "mpc_bco", "bco", "bc", "bc_bco", "d2_mpc_bco", "mpc_bco_context", "d2_bc", "d2_bc_bco"
    ]  # fmt: skip
    assert reproduction.BC_SOURCES == {"bc_bco": "bc", "d2_bc_bco": "d2_bc"}
    # the context controller's static weights at D1's static MPC-BCO's chosen rate
    assert reproduction.STATIC_SOURCES == {"mpc_bco_context": "mpc_bco"}
    assert reproduction._later_rates("mpc_bco_context", {"mpc_bco": {"lr": 0.3}}) == {
        "static_lr": 0.3
    }
    bad = replace(X.EXPERIMENTS["d1-indirect"], static_lr_from="d3-static")
    with pytest.raises(InvalidInputError, match="static_lr_from 'd3-static' is not an experiment"):
        X.check_registry({"d1-indirect": bad})
    assert reproduction.SL_STARTS == {"d2_mpc_bco": "sl", "mpc_bco_context": "sl_context"}
    assert training.SL_TARGET == {"d2-indirect": "end", "d1-indirect": "mean"}
    assert cli._POLICY_KEY == {
        "d1-static": "mpc_bco",
        "d1-indirect": "mpc_bco",
        "d2-indirect": "mpc_bco",
        "bco": "bco",
        "bc": "bc",
        "bc-bco": "bc_bco",
        "d2-bc": "bc",
        "d2-bc-bco": "bc_bco",
    }
    old_names = {
        "human": "human",
        "bc": "BC",
        "bc_bco": "BC + BCO",
        "bco": "BCO (random start)",
        "mpc_bco": "MPC-BCO",
        "sl": "SL",
        "sl_context": "context SL",
        "mpc_bco_context": "context MPC-BCO",
    }
    assert {k: report._NAMES[k] for k in old_names} == old_names
    s = settings.ExperimentSettings()
    rates = {"d1-static": s.lr, "bc": s.lr_bc, "d2-bc": s.lr_bc}
    assert {n: s.base_lr(n) for n in X.EXPERIMENTS} == {
        n: rates.get(n, s.lr_mlp) for n in X.EXPERIMENTS
    }


def test_each_record_describes_its_policy(track):
    """The head, parametrization and learned parameters a record names are those of the
    policy it makes; the dataset follows :func:`dataset_dir`'s naming rule."""
    for n, e in X.EXPERIMENTS.items():
        p = training.make_policy(n, track, 4.5, VehicleParams(), seed=2)
        if e.is_mpc:
            assert isinstance(p, MPCPolicyNet) and p.mpc.parametrization is not None
            assert tuple(p.mpc.parametrization.learnable) == tuple(e.params.learnable)
        else:
            assert isinstance(p, MLPPolicy)
        assert set(learned_values(p)) == set(e.learned), n
        assert (e.dataset == "D2") == n.startswith("d2"), n  # dataset_dir's rule


def test_dataset_dir_picks_each_experiments_dataset(tmp_path):
    for d in X.DATASETS:
        (tmp_path / d).mkdir()
        (tmp_path / d / "meta.json").write_text("{}")
    for n, e in X.EXPERIMENTS.items():
        assert dataset_dir(tmp_path, n) == tmp_path / e.dataset


def _fake() -> X.Experiment:
    return replace(
        X.EXPERIMENTS["d1-indirect"],
        name="d1-fake",
        results_key="mpc_bco_fake",
        train_key="mpc_bco",
        label="fake MPC-BCO",
        sl_key="sl_fake",
        sl_label="fake SL",
        lr="mpc",
        static_lr_from=None,
    )


def test_a_new_record_reaches_every_derived_table(track):
    reg = {**X.EXPERIMENTS, "d1-fake": _fake()}
    X.check_registry(reg)
    assert X.names(reg)[-1] == "d1-fake" and X.names() == settings.EXPERIMENTS
    assert X.repro_runs(reg)["mpc_bco_fake"] == ("d1-fake", "D1")
    assert X.sl_starts(reg)["mpc_bco_fake"] == "sl_fake"
    assert X.sl_targets(reg)["d1-fake"] == "mean"
    assert X.report_names(reg)["mpc_bco_fake"] == "fake MPC-BCO"
    assert X.report_names(reg)["sl_fake"] == "fake SL"
    assert X.train_keys(reg)["d1-fake"] == "mpc_bco"
    assert X.get_experiment("d1-fake", reg) is reg["d1-fake"]
    s = settings.ExperimentSettings()
    assert s.base_lr(reg["d1-fake"]) == s.lr  # its own rate kind, not its template's
    p = reg["d1-fake"].make_policy(track, 4.5, VehicleParams(), seed=1)
    assert set(learned_values(p)) == {"W_d", "W_th", "W_dd"}
    # the shipped registry is untouched
    assert "d1-fake" not in X.EXPERIMENTS and "mpc_bco_fake" not in reproduction.REPRO_RUNS


def test_unknown_experiments_are_refused_naming_the_known_ones(track):
    for call in (
        lambda: training.make_policy("d3-static", track, 4.5, VehicleParams()),
        lambda: settings.ExperimentSettings().base_lr("d3-static"),
        lambda: X.get_experiment("d3-static"),
    ):
        with pytest.raises(UnknownOptionError, match=r"unknown experiment 'd3-static'.*d1-static"):
            call()


@pytest.mark.parametrize(
    "change, match",
    [
        ({"dataset": "D3"}, "dataset must be one of"),
        ({"lr": "fast"}, "lr must be one of"),
        ({"head": None}, "head and params must be given together"),
        ({"sl_key": None}, "sl_target, sl_key and sl_label must be given together"),
        ({"sl_target": "start"}, "sl_target must be None or one of"),
        ({"bc_start": False, "closed_loop": False}, "nothing would be trained"),
        ({"name": ""}, "non-empty string"),
    ],
)
def test_a_malformed_record_is_refused(change, match):
    with pytest.raises(InvalidInputError, match=match):
        replace(_fake(), **change)


def test_colliding_keys_are_refused():
    clash = replace(_fake(), results_key="bc")
    with pytest.raises(InvalidInputError, match="key 'bc' is already used by experiment 'bc'"):
        X.check_registry({**X.EXPERIMENTS, "d1-fake": clash})
    with pytest.raises(InvalidInputError, match="key 'human' is already used by the human"):
        X.check_registry({"d1-fake": replace(_fake(), sl_key="human")})
    with pytest.raises(InvalidInputError, match="must be the Experiment named 'x'"):
        X.check_registry({"x": _fake()})


def test_every_supervised_target_is_the_offset_it_names(monkeypatch):
    """``supervised_pretrain``'s targets on a shipped lap: ``"end"`` the offset 2 s after the
    window's start, ``"mean"`` its mean over those 2 s, ``"ahead"`` its mean 2-3 s ahead,
    ``"here"`` the offset at the start (the per-stage reference's: the head is read at each
    stage's own station); the input is the curvature ahead of the start in every case."""
    import torch

    from lmpcil.human import SHIPPED_DEMOS, load_dataset
    from lmpcil.learning import ContextHead
    from lmpcil.road import load_track

    track = load_track(None)
    lap = load_dataset(SHIPPED_DEMOS / "D1").laps[0]
    seen: dict = {}

    def capture(head, chi, target_d, epochs, seed):
        seen["chi"], seen["target"] = chi, target_d
        return []

    monkeypatch.setattr(training, "pretrain_indirect", capture)
    s0 = torch.as_tensor(lap.s, dtype=torch.float64)
    d = torch.as_tensor(lap.d, dtype=torch.float64)
    first, step = 0, 5  # the windows start every 0.5 s from the lap's start
    targets = {}
    for target in X.SL_TARGETS:
        training.supervised_pretrain(
            ContextHead(4.5), [lap], settings.ExperimentSettings(), track, target
        )
        chi, got = seen["chi"], seen["target"]
        torch.testing.assert_close(chi[3], track.lookahead(s0[first + 3 * step]))
        targets[target] = got
    i = first + 3 * step
    torch.testing.assert_close(targets["here"][3], d[i])
    torch.testing.assert_close(targets["end"][3], d[i + 20])
    torch.testing.assert_close(targets["mean"][3], d[i + 1 : i + 21].mean())
    torch.testing.assert_close(targets["ahead"][3], d[i + 20 : i + 31].mean())
    with pytest.raises(UnknownOptionError, match="unknown SL target 'later'"):
        training.supervised_pretrain(
            ContextHead(4.5), [lap], settings.ExperimentSettings(), track, "later"
        )
