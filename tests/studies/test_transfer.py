"""The transfer section (issue 34, point 5): its rows, the MPC models of each car (known and
identified from one lap of the car's own demonstrations), one evaluation end to end on car B's
multi-body model against car B's demonstrations, the criteria and the report, and when the
section is skipped."""

from __future__ import annotations

from dataclasses import replace

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.human import SHIPPED_DEMOS, load_dataset
from lmpcil.road import paper_track
from lmpcil.studies import transfer as t
from lmpcil.studies.reproduction import _Source, _transfer_inputs, _transfer_task
from lmpcil.studies.settings import ExperimentSettings
from lmpcil.studies.training import make_policy
from lmpcil.vehicle import VehicleParams, car_of_commonroad


@pytest.fixture(scope="module")
def cars():
    return {c: {n: load_dataset(t.car_root(c) / n) for n in ("D1", "D2")} for c in t.TRANSFER_CARS}


def test_the_shipped_cars_b_are_the_same_driver_on_other_cars(cars):
    a = load_dataset(SHIPPED_DEMOS / "D2").meta
    assert t.TRANSFER_CARS == ("vehicle2", "vehicle3", "pacejka")
    for car, sets in cars.items():
        for name, ds in sets.items():
            plant = ds.meta["plant"]
            if car == "pacejka":
                assert plant["name"] == "nonlinear"
            else:
                assert plant["name"] == "commonroad" and f"vehicle{plant['params_id']}" == car
            assert ds.meta["driver"] == load_dataset(SHIPPED_DEMOS / name).meta["driver"]
            assert ds.meta["seed"] == a["seed"]
            assert [lap.number for lap in ds.laps] == [1, 2, 10]
    with pytest.raises(InvalidInputError, match="unknown car 'vehicle9'"):
        t.car_root("vehicle9")


def test_rows_cover_every_car_model_and_baseline():
    rows = t.transfer_rows()
    on_a = [r for r in rows if r[0] == "vehicle1"]
    assert {r[4] for r in on_a} == {"A"}  # on car A only its own model
    for car in t.TRANSFER_CARS:
        keys = {(r[1], r[2]) for r in rows if r[0] == car}
        for m in t.MODELS:
            assert ("D1", f"mpc_bco:{m}") in keys and ("D2", f"mpc_bco:{m}") in keys
        assert {("D1", k) for k in t.NETWORKS} <= keys
        assert ("D2", "sl:A") in keys and ("D2", "mpc_bco_paper") in keys


def test_models_known_and_identified_from_one_lap(cars):
    models = t.transfer_models(load_dataset(SHIPPED_DEMOS / "D1"), cars)
    assert models["A"][0] == car_of_commonroad(1).params
    assert t.model_of(models, "pacejka", "D2", "B-known") == VehicleParams()
    for car in t.TRANSFER_CARS:
        if car != "pacejka":
            known = car_of_commonroad(int(car[-1])).params
            assert t.model_of(models, car, "D2", "B-known") == known
        params, rec = models[car]["D2"]["B-identified"]
        assert rec["laps"] == [1] and rec["val_laps"] == [2] and rec["fitted"] == ["cf", "cr"]
        rms = rec["prediction_rms"]
        if car == "pacejka":  # its known car is VehicleParams(), identify's default
            assert rms["identified"]["3s"]["d"] < 1.2 * rms["default"]["3s"]["d"]
        else:
            assert rms["identified"]["3s"]["d"] < 0.5 * rms["default"]["3s"]["d"]
        assert params.m == models["A"][0].m  # start: car A's model; cf, cr fitted
    assert t.model_of(models, "vehicle1", "D1", "B-known") == models["A"][0]
    recs = t.model_records(models)
    assert set(recs) == {"A", *t.TRANSFER_CARS}


def test_one_row_drives_car_b_against_car_bs_demonstrations():
    track = paper_track()
    d2 = load_dataset(SHIPPED_DEMOS / "D2")
    policy = make_policy("d2-indirect", track, d2.lane_width, car_of_commonroad(1).params)
    state = policy.state_dict()
    st = replace(ExperimentSettings.quick(), val_windows=1)
    root = _Source(str(SHIPPED_DEMOS.resolve()))
    on_b, human_b = _transfer_task("d2-indirect", "D2", root, state, st, "vehicle2", None)
    on_a, human_a = _transfer_task("d2-indirect", "D2", root, state, st, "vehicle1", None)
    assert on_b["safety_violations"] == 0
    assert on_b["imitation_sq"] != on_a["imitation_sq"]  # another car, other demonstrations
    assert human_b["comfort"] != human_a["comfort"]
    # exactly car 2's multi-body model against car 2's demonstrations
    from lmpcil.studies.evaluation import evaluate
    from lmpcil.vehicle import MultiBodyBatch, VehicleParams

    policy = make_policy("d2-indirect", track, d2.lane_width, VehicleParams())
    policy.load_state_dict(state)
    b = load_dataset(t.car_root("vehicle2") / "D2")
    plant = MultiBodyBatch(track, params_id=2)
    assert evaluate(policy, b, [10], st, track, plant=plant) == (on_b, human_b)
    on_a_car_b, _ = evaluate(policy, b, [10], st, track, plant=MultiBodyBatch(track))
    assert on_a_car_b != on_b  # the car matters, not only the demonstrations


def _fake(imitation: dict) -> dict:
    """A transfer section with ``imitation[(car, dataset, row)]`` and no violations."""
    tr: dict = {}
    for (car, name, row), v in imitation.items():
        cell = {"imitation_sq": v, "safety_violations": 0.0, "comfort": 1.0}
        tr.setdefault(car, {}).setdefault(name, {})[row] = cell
    return tr


def _section(b_known: float) -> dict:
    a = "vehicle1"
    vals = {(a, "D1", "mpc_bco:A"): 1.0, (a, "D2", "mpc_bco:A"): 2.0, (a, "D2", "sl:A"): 3.0}
    vals.update({(a, "D1", k): 1.0 for k in t.NETWORKS})
    for car in t.TRANSFER_CARS:
        vals.update({(car, "D1", k): 1.2 for k in t.NETWORKS})
        vals.update({(car, "D1", f"mpc_bco:{m}"): 1.2 for m in t.MODELS})
        vals.update(
            {
                (car, "D2", "mpc_bco:A"): 10.0,
                (car, "D2", "mpc_bco:B-known"): b_known,
                (car, "D2", "mpc_bco:B-identified"): 4.0,
                (car, "D2", "sl:A"): 6.0,
                (car, "D2", "sl:B-known"): 6.0,
            }
        )
    return _fake(vals)


def test_criteria_hold_and_fail_where_they_should():
    good = t.transfer_verdicts(_section(b_known=4.0))
    assert all(v["holds"] in (True, None) for v in good)
    assert {v["what"].split(" (")[0] for v in good if v["holds"] is None} == {
        f"D1 {k}" for k in t.NETWORKS
    }
    bad = t.transfer_verdicts(_section(b_known=7.0))  # above SL's 6 and above half of 10
    failed = [v for v in bad if v["holds"] is False]
    assert {v["car"] for v in failed} == set(t.TRANSFER_CARS)
    assert all("model B-known" in v["what"] for v in failed)
    worse = _section(b_known=4.0)
    worse["vehicle3"]["D1"]["mpc_bco:B-known"]["imitation_sq"] = 1.6  # 1.6x its 1.0 on car A
    (v,) = [v for v in t.transfer_verdicts(worse) if v["holds"] is False]
    assert v["car"] == "vehicle3" and "D1 MPC-BCO, model B-known" in v["what"]
    assert v["ratio"] == pytest.approx(1.6)


def test_report_section_and_skip_reason():
    tr = _section(b_known=4.0)
    lines = t.transfer_lines({"transfer": tr, "transfer_verdicts": t.transfer_verdicts(tr)})
    text = "\n".join(lines)
    assert "### D2: imitation_sq" in text and "MPC-BCO, model B known" in text
    assert "| MPC-BCO, model B known | - | 4 | 4 | 4 |" in text.replace(".000", "")
    assert "holds" in text
    skipped = t.transfer_lines({"transfer": {}, "transfer_skipped": "not asked for"})
    assert skipped[-1] == "Skipped: not asked for."


def test_the_pipeline_routes_every_row_and_aggregates_over_seeds():
    """The section's tasks, stubbed: every row of every seed reaches its task with its car,
    dataset and model; the runs of car A's model are trained per seed; the per-seed tables,
    their aggregate over seeds, the criteria, the report and the figure are built from them."""
    import lmpcil.studies.reproduction as r

    models = {"A": ("model-A", {"name": "A"})}
    for car in t.TRANSFER_CARS:
        models[car] = {"B-known": (f"{car}-known", {})}
        for name in ("D1", "D2"):
            models[car][name] = {"B-identified": (f"{car}-{name}-id", {})}

    class Tasks:
        root, sts = _Source("root"), {0: "st0", 1: "st1"}
        sl = {s: {"d2_mpc_bco": ({"sl": s}, [0.1])} for s in (0, 1)}

        def train(self, key, s, lr, **kw):
            return ("train", key, s, kw)

        def run(self, calls):
            out = []
            for c in calls:
                if c[0] == "train":
                    model = c[3].get("mpc_model")
                    out.append({"state": {"run": c[1], "seed": c[2], "model": model}})
                    continue
                kind, name, root, state, st, car, model = c[1]
                value = 1.0 + int(st[-1]) + (0.5 if model is not None else 0.0)
                out.append(({"imitation_sq": value, "safety_violations": 0.0, "model": model},
                            {"human": car}))  # fmt: skip
            return out

    tasks = Tasks()
    lrs = {k: {"lr": 0.1} for k in r.REPRO_RUNS}
    runs = {s: {k: {"state": {"run": k, "seed": s}} for k in r.REPRO_RUNS} for s in (0, 1)}
    r._train_other_seeds(tasks, [0, 1], lrs, runs, {0: {}, 1: {}}, models)
    for s in (0, 1):
        for key in t.TRANSFER_RUNS.values():
            assert runs[s][f"t:{key}"]["state"] == {"run": key, "seed": s, "model": "model-A"}
    calls, where = r._transfer_calls(tasks, [0, 1], runs, models)
    evals = dict(zip(where, tasks.run(calls), strict=True))
    assert len(evals) == 2 * len(t.transfer_rows())
    net = {"imitation_sq": 0.25, "safety_violations": 0.0}
    for s in (0, 1):
        evals.update({(s, "commonroad", k): (net, {}) for k in t.NETWORKS})
    per_seed = [r._seed_transfer(s, evals) for s in (0, 1)]
    assert set(per_seed[0]) == {"vehicle1", *t.TRANSFER_CARS}
    assert per_seed[0]["vehicle1"]["D1"]["bc"] is net  # car A's networks: Table 2's
    v3 = per_seed[1]["vehicle3"]
    assert v3["D2"]["mpc_bco:B-identified"]["model"] == "vehicle3-D2-id"
    assert v3["D1"]["mpc_bco:B-known"]["model"] == "vehicle3-known"
    assert v3["D2"]["sl:A"]["model"] == "model-A" and v3["D2"]["mpc_bco_paper"]["model"] is None
    assert v3["D1"]["human"] == {"human": "vehicle3"}
    agg = r._aggregate(per_seed)
    cell = agg["pacejka"]["D2"]["mpc_bco:B-known"]["imitation_sq"]
    assert cell == {"mean": 2.0, "sd": pytest.approx(0.7071067811865476)}
    verdicts = t.transfer_verdicts(agg)
    assert {v["car"] for v in verdicts} == set(t.TRANSFER_CARS)
    assert "## Transfer between cars" in "\n".join(t.transfer_lines({"transfer": agg}))


def test_the_section_is_skipped_on_other_data(tmp_path):
    d1 = load_dataset(SHIPPED_DEMOS / "D1")
    models, why = _transfer_inputs(False, None, None, d1)
    assert models is None and why == "not asked for (transfer=False, --no-transfer)"
    models, why = _transfer_inputs(True, tmp_path, None, d1)
    assert models is None and "not the shipped ones" in why
    models, why = _transfer_inputs(True, None, tmp_path / "track.json", d1)
    assert models is None and "track is not the shipped one" in why
    models, why = _transfer_inputs(True, None, None, d1, "nonlinear")
    assert models is None and "train on 'nonlinear'" in why


def test_the_figure_draws_every_car_and_says_where_it_comes_from():
    tr = _section(b_known=4.0)
    fig = t.plot_transfer({"transfer": tr, "seeds": [0, 1, 2], "test_laps": [10]})
    axes = fig.get_axes()
    assert [ax.get_title() for ax in axes] == [
        "D1: trained on vehicle 1, test lap [10]",
        "D2: trained on vehicle 1, test lap [10]",
    ]
    labels = [t_.get_text() for t_ in axes[1].get_legend().get_texts()]
    assert labels == ["vehicle1", "vehicle2", "vehicle3", "pacejka"]
    assert "seeds [0, 1, 2]" in fig._suptitle.get_text()
