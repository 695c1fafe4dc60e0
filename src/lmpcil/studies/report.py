"""The reproduction's markdown report (``REPORT.md``) from its ``results.json``."""

from __future__ import annotations

from pathlib import Path

from .experiments import report_names
from .ladders import ladder_lines
from .settings import D1_POLICIES, D2_POLICIES, METRIC_KEYS
from .tables import fmt, header
from .tables import row as table_row
from .transfer import transfer_lines


def _display_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (reports stay
    portable), the shipped demonstrations by name, else absolute."""
    from ..human import SHIPPED_DEMOS

    if Path(path).resolve() == SHIPPED_DEMOS.resolve():
        return "lmpcil/data/demos (shipped with the package)"
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(Path(path).resolve())


#: ``key -> label`` of every run, SL start and the human (derived from the registry
#: :data:`lmpcil.studies.experiments.EXPERIMENTS`).
_NAMES = {**report_names(), "d3rlpy_bc": "d3rlpy BC", "d3rlpy_td3bc": "d3rlpy TD3+BC"}
#: The d3rlpy rows (:mod:`lmpcil.studies.offline`), shown where the results hold them.
_OFFLINE_COLS = ("d3rlpy_bc", "d3rlpy_td3bc")


_PLANT_NAMES = {
    "commonroad": "CommonRoad multi-body car (the demonstrator's)",
    "commonroad-reference": "CommonRoad multi-body car (CommonRoad's own function, SciPy)",
    "nonlinear": "Pacejka plant",
}


def report_markdown(results: dict) -> str:
    """REPORT.md text from :func:`reproduce`'s results."""
    lines = [
        *_intro_lines(results),
        *_table1_lines(results),
        *_policy_table_lines(results),
        *_verdict_lines(results),
        *_baseline_lines(results),
        *_transient_lines(results),
        *_significance_lines(results),
        *_generalization_lines(results),
        *ladder_lines(results, _GEN_NAMES),
        *_d2_training_lines(results),
        *transfer_lines(results),
    ]
    return "\n".join(lines)


def _intro_lines(results: dict) -> list[str]:
    """The title, the data and seeds, the training set-up and the metric definitions."""
    seeds = results["seeds"]
    several = len(seeds) > 1
    spread = (
        f"mean +- sample standard deviation over seeds {seeds}"
        if several
        else f"one seed ({seeds[0]})"
    )
    return [
        "# MPC-BCO on the synthetic demonstrations",
        "",
        f"Data: `{results['data']}`"
        + (f" on track `{results['track']}`" if "track" in results else "")
        + f"; quick = {results['quick']}; {spread}; "
        f"wall time {results['wall_s']:.0f} s on this machine, "
        f"{results.get('backend', 'in-process')}.",
        "",
        f"Policies trained on laps 1-2 with the closed loop on the "
        f"**{_PLANT_NAMES[results['train_plant']]}** (`train_plant = "
        f"{results['train_plant']}`, simulator gradient from the MPC model); epochs and "
        f"learning rates chosen on validation lap {results['val_laps']}; every table on "
        f"test lap {results['test_laps']} (5 seeded random 10 s windows; seeds change "
        "the initialisation, the window order and these windows).",
        "",
        "Metric definitions: see `lmpcil.studies.evaluation` (imitation_sq = sum over t >= 5 s of "
        "(d - d*)^2 [m^2]; comfort = integral of a_y^2 dt [m^2/s^3] over the window, "
        "comfort_after_ts the same over t >= 5 s; safety = samples with |d| > w/2).",
        "",
        *_plant_lines(results),
    ]


def _plant_lines(results: dict) -> list[str]:
    """Which car each table's plant is (``results["plants"]``, the plants' ``describe()``;
    absent in results of before 0.9)."""
    plants = results.get("plants") or {}
    lines = []
    for name, rec in plants.items():
        params = rec.get("params") or {}
        car = params.get("vehicle") or ", ".join(
            f"{k} {fmt(params[k])}" for k in ("m", "iz", "cf", "cr", "mu") if k in params
        )
        lines.append(f"- `{name}`: {rec.get('model', name)}; {car}")
    return (
        ["Plants (`plants` in results.json, with every parameter):", "", *lines, ""]
        if lines
        else []
    )


def _table1_lines(results: dict) -> list[str]:
    """Table 1: D1's learned static parameters."""
    lines = [
        "## Table 1: learned static parameters (D1)",
        "",
        "| laps | W_d | W_th | W_dd | dbar [m] | val loss [m^2] |",
        "|---|---|---|---|---|---|",
    ]
    for row in results["table1"]:
        lines.append(
            f"| {row['laps']} | {fmt(row['W_d'])} | {fmt(row['W_th'])} | "
            f"{fmt(row['W_dd'])} | {fmt(row['dbar'])} | {fmt(row['val_loss'])} |"
        )
    return lines


def _policy_table_lines(results: dict) -> list[str]:
    """Table 2 and the D2 table on each plant, and the context MPC-BCO's learned weights."""
    lines: list[str] = []
    for title, table, cols in (
        ("Table 2: test lap (D1)", "table2", D1_POLICIES),
        ("D2: indirect controller (SL, then MPC-BCO) and the networks", "d2", D2_POLICIES),
    ):
        for plant in ("commonroad", "nonlinear"):
            rows = results[table][plant]
            shown = [*cols, *(c for c in _OFFLINE_COLS if c in rows)]  # the d3rlpy rows, if run
            lines += [
                "",
                f"## {title}, on the {_PLANT_NAMES[plant]}",
                "",
                *header("metric", *(_NAMES[c] for c in shown)),
            ]
            for k in METRIC_KEYS:
                lines.append(table_row(k, *(fmt(rows[c][k]) for c in shown)))
    lines += _offline_lines(results)
    lines += [
        "",
        "Context MPC-BCO (`d1-indirect`): D1's cost with the offset reference "
        "`dbar = (w/2) tanh(g(chi))` from an MLP of the curvature ahead (D2's context) and "
        "static weights, pretrained by SL on the mean demonstrated offset over the next 2 s "
        "(context SL), then refined by MPC-BCO, its static weights in a parameter group of "
        "their own at D1's static MPC-BCO's chosen rate. Its learned weights: "
        + ", ".join(f"{k} {fmt(v)}" for k, v in results.get("learned_context", {}).items())
        + ".",
    ]
    return lines


def _offline_lines(results: dict) -> list[str]:
    """What the d3rlpy rows are (or the note that they were not run)."""
    off = results.get("offline") or {}
    if "note" in off:
        return ["", f"*{off['note']}.*"]
    if not off.get("lr"):
        return []
    rates = "; ".join(
        f"{k}: {v['lr']:.3g} (tried "
        + ", ".join(f"{r['lr']:.3g}: {r['val_loss']:.4g}" for r in v["search"])
        + ")"
        for k, v in off["lr"].items()
    )
    steps = ", ".join(f"{k} {v}" for k, v in off.get("steps", {}).items())
    return [
        "",
        "d3rlpy rows (`lmpcil.studies.offline`, the `baselines` extra): "
        + "; ".join(off.get("methods", {}).values())
        + ", trained on the Minari export of laps 1-2 (the environment's observations, "
        "actions and lane-keeping reward) with d3rlpy's defaults, observations standardized, "
        f"actions min-max scaled to the data's range; gradient steps: {steps}. Learning rates "
        "chosen on the first seed by the closed-loop imitation loss on validation lap 9 "
        f"[m^2]: {rates}.",
    ]


def _verdict_lines(results: dict) -> list[str]:
    """Win, tie or lose of each policy against the baselines (empty without verdicts)."""
    lines: list[str] = []
    if results.get("verdicts"):
        lines += [
            "",
            "## Win, tie or lose against the baselines (D1 and D2, test lap)",
            "",
            "Lower is better for every metric; a win or a loss only where |difference of "
            "means| > 2 sqrt(sd_a^2 + sd_b^2) over the seeds, else a tie "
            "(`-`: one seed, no spread to judge by).",
            "",
            "| plant | policy | against | metric | policy's value | other's value | verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for v in results["verdicts"]:
            pre = "D2 " if v.get("table") == "d2" else ""
            lines.append(
                f"| {v['plant']} | {pre}{_NAMES[v['policy']]} | {pre}{_NAMES[v['other']]} | "
                f"{v['metric']} | {fmt(v['value'])} | {fmt(v['other_value'])} | "
                f"**{v['verdict']}** |"
            )
    return lines


def _baseline_lines(results: dict) -> list[str]:
    """The baselines, the learning-rate search and BC's held-out loss."""
    lines: list[str] = []
    lines += [
        "",
        "## Baselines and learning rates",
        "",
        "BC: the 2 x 32 MLP fitted to the demonstrated steering rates (state and "
        "look-ahead curvature in); BC + BCO: BC, then the closed-loop training of "
        "MPC-BCO (same data, windows, loss); BCO: the paper's random start. "
        "Learning rates searched on the first seed (closed-loop loss on the validation "
        "lap; BC's is its supervised rate):",
        "",
        "| policy | tried: validation loss [m^2] | chosen |",
        "|---|---|---|",
    ]
    for key, v in results["lr"].items():
        tried = ", ".join(f"{r['lr']:.3g}: {r['val_loss']:.4g}" for r in v["search"])
        static = f" (static weights {v['static_lr']:.3g})" if v.get("static_lr") else ""
        lines.append(f"| {key} | {tried} | {v['lr']:.3g}{static} |")
    bc = results["bc"]["bc"]
    lines += [
        "",
        f"BC held-out (validation lap) steering-rate MSE: {fmt(bc['held_out_loss'])} "
        f"(rad/s)^2 (training {fmt(bc['train_loss_final'])}).",
    ]
    return lines


def _transient_lines(results: dict) -> list[str]:
    """The start transient: cold against warm starts in each test window's first second."""
    lines: list[str] = []
    tr = results["transient"]
    lines += [
        "",
        "## The start transient",
        "",
        "Comfort of MPC-BCO in the first second of each test window, cold start (zero "
        "input linearization, as in the tables) against a warm start from the "
        "demonstration's input just before the window, held over the horizon:",
        "",
        "| | comfort, first 1 s [m^2/s^3] | mean peak abs(a_y), first 1 s [m/s^2] | "
        "comfort, window | max change of the first input vs cold [rad/s] |",
        "|---|---|---|---|---|",
    ]
    for name in ("human", "cold", "warm_recent_input", "warm_demo_next_inputs"):
        r = tr[name]
        lines.append(
            f"| {name} | {fmt(r['comfort_first_s'])} | {fmt(r['peak_ay_first_s'])} "
            f"| {fmt(r.get('comfort', '-'))} | "
            f"{fmt(r.get('first_input_change_vs_cold', '-'))} |"
        )
    lines += [
        "",
        "(`warm_demo_next_inputs` linearizes along the human's own next N inputs, an "
        "oracle no controller has: it shows how much the linearization point can matter "
        "at all.)",
    ]
    return lines


def _significance_lines(results: dict) -> list[str]:
    """The differences beyond two standard deviations over the seeds (a note with one seed)."""
    several = len(results["seeds"]) > 1
    lines: list[str] = []
    if several:
        sig = results["significant"]
        lines += [
            "",
            "## Differences beyond two standard deviations",
            "",
            "Each MPC-BCO policy against each other policy where |difference of means| > "
            "2 sqrt(sd_a^2 + sd_b^2) over the seeds:",
            "",
        ]
        if sig:
            lines += [
                "| table | plant | metric | policy | its value | other | other's value |",
                "|---|---|---|---|---|---|---|",
            ]
            for r in sig:
                lines.append(
                    f"| {r['table']} | {r['plant']} | {r['metric']} | "
                    f"{_NAMES[r.get('policy', 'mpc_bco')]} | "
                    f"{r['mpc_bco']:.4g} | {_NAMES[r['other']]} | "
                    f"{r['other_value']:.4g} |"
                )
        else:
            lines.append("None.")
    else:
        lines += [
            "",
            "One seed: no spread, so no difference is called significant (`--seeds K` for K > 1).",
        ]
    return lines


def _d2_training_lines(results: dict) -> list[str]:
    """D2's closed-loop validation loss during MPC-BCO and the figures."""
    lines: list[str] = []
    d2t = results["d2_training"]
    losses = [round(v["mean"] if isinstance(v, dict) else v, 3) for v in d2t["loss_history"]]
    change = d2t["closed_loop_loss_change"]
    change = change["mean"] if isinstance(change, dict) else change
    lines += [
        "",
        f"D2 closed-loop validation loss during MPC-BCO: {losses}"
        f" (change from the SL start: {100 * change:.0f}%).",
        "",
        "![loss](loss.png)",
        "",
        "![D1 lap](d1_lap.png)",
        "",
        "![D2 lap](d2_lap.png)",
        "",
    ]
    for name in results.get("road_figures", []):
        lines += [f"![{name[:-4]}]({name})", ""]
    return lines


_GEN_NAMES = {
    **_NAMES,
    "d2_human": "D2 human",
    "d2_sl": "D2 SL",
    "d2_mpc_bco": "D2 MPC-BCO",
    "mpc_bco_soft": "MPC-BCO, soft",
    "mpc_bco_context_soft": "context MPC-BCO, soft",
    "d2_sl_soft": "D2 SL, soft",
    "d2_mpc_bco_soft": "D2 MPC-BCO, soft",
}
_SOFT_COLS = ("mpc_bco_soft", "mpc_bco_context_soft", "d2_sl_soft", "d2_mpc_bco_soft")
#: The generalization table's columns: D1's policies on D1's lane, then D2's on D2's.
_GEN_COLS = (
    "human",
    "bc",
    "bc_bco",
    "bco",
    "mpc_bco",
    "mpc_bco_context",
    "d2_human",
    "d2_sl",
    "d2_bc",
    "d2_bc_bco",
    "d2_mpc_bco",
)


def _pct(v) -> str:
    """A fraction as a percentage (mean +- sd when over seeds); "-" when missing."""
    if v is None:
        return "-"
    if isinstance(v, dict):
        return f"{100 * v['mean']:.0f} +- {100 * v['sd']:.0f}%"
    return f"{100 * v:.0f}%"


def _generalization_lines(results: dict) -> list[str]:
    """The generalization table (per metric, conditions x policies) and the human-likeness
    test's accuracies."""
    return _conditions_lines(results) + _likeness_lines(results)


def _conditions_lines(results: dict) -> list[str]:
    """The generalization tables, one per metric, and the soft-row table (empty without them)."""
    gen = results.get("generalization") or {}
    if not gen:
        return []
    conds = results.get("conditions", {})
    lines = [
        "",
        "## Generalization: unseen roads and stresses (demonstrator's car)",
        "",
        "Each policy driven on the CommonRoad multi-body car under each condition "
        "(`lmpcil.studies.conditions`; `lmpcil evaluate --condition NAME`), from the starts "
        "of 8 seeded random 10 s windows of the human's: the test lap of the training road, "
        "or every lap of an unseen road's own demonstrations. D1's policies on D1's lane "
        "(4.5 m), D2's on D2's (8 m); imitation against the human's demonstration of the "
        "same window (the human's column: his own, undisplaced drive); safety against the "
        "condition's lane.",
        "",
        "| condition | what changes | why it is drivable |",
        "|---|---|---|",
    ]
    for c in gen:
        info = conds.get(c, {})
        lines.append(f"| {c} | {info.get('what', '')} | {info.get('why', '')} |")
    cols = [c for c in _GEN_COLS if c in next(iter(gen.values()))]
    for metric, title in (
        ("safety_violations", "samples outside the lane (all windows)"),
        ("max_excursion_m", "largest excursion beyond the lane edge [m]"),
        ("max_deviation_m", "largest distance from the human's path, whole window [m]"),
        ("max_deviation_after_ts_m", "largest distance from the human's path, t >= 5 s [m]"),
        ("imitation_sq", "imitation_sq [m^2] (t >= 5 s, as the training loss)"),
        ("comfort", "comfort [m^2/s^3]"),
        ("infeasible", "windows where the MPC's QP stayed infeasible (car frozen there)"),
        ("fallback_steps", "steps whose hard QP was infeasible, solved with soft lane rows"),
        ("start_outside_lane", "windows starting outside the condition's lane"),
    ):
        lines += [
            "",
            f"### {title}",
            "",
            *header("condition", *(_GEN_NAMES[c] for c in cols)),
        ]
        for cond, rows in gen.items():
            lines.append(table_row(cond, *(fmt(rows[c].get(metric)) for c in cols)))
    return lines + _soft_lines(gen)


def _soft_lines(gen: dict) -> list[str]:
    """The MPC policies with soft lane rows, under each condition (empty without them)."""
    lines: list[str] = []
    soft = [c for c in _SOFT_COLS if c in next(iter(gen.values()))]
    if soft:
        lines += [
            "",
            "### The MPC policies with soft lane rows",
            "",
            "The same trained policies, their lane rows softened (L1 + quadratic slack "
            "penalty, `LaneKeepingConfig(soft=True)`, weights 1e3 and 10): the QP is always "
            "feasible, so no car is frozen; what it costs in lane keeping. Each cell: "
            "samples outside / largest excursion [m] / largest distance from the human [m].",
            "",
            *header("condition", *(_GEN_NAMES[c] for c in soft)),
        ]
        for cond, rows in gen.items():
            cells = [
                f"{fmt(rows[c]['safety_violations'], 3)} / {fmt(rows[c]['max_excursion_m'], 2)}"
                f" / {fmt(rows[c]['max_deviation_m'], 3)}"
                for c in soft
            ]
            lines.append(table_row(cond, *cells))
    return lines


def _likeness_lines(results: dict) -> list[str]:
    """The human-likeness test: the classifier's held-out accuracy per policy."""
    lines: list[str] = []
    like = results.get("human_likeness") or {}
    if like:
        lines += [
            "",
            "## Human-likeness: can a classifier tell the policy from the human?",
            "",
            "Held-out accuracy of a logistic regression on 16 features of 10 s windows "
            "(mean, sd, peak and RMS change of d, heading error, a_y and steering rate), "
            "5-fold cross-validated (a human window and the policy's window from the same start "
            "in the same fold), 10 shuffles; the policy drives from the start of every "
            "non-overlapping window of laps 3-10 on the demonstrator's car. **50% means "
            "indistinguishable**, 100% always told apart. `human`, `D2 human`: the human's odd "
            "laps against his even laps (the floor; 32 pairs, the policies 64). a_y by one "
            "estimator for both (from the states). Spread: "
            + ("over the seeds." if len(results["seeds"]) > 1 else "over the CV shuffles."),
            "",
            "| policy | accuracy, path (d, heading, a_y) | accuracy, all 16 | spread | windows "
            "| d alone | heading error alone | a_y alone | steering rate alone |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for k, v in like.items():
            acc = v["accuracy"]
            if isinstance(acc, dict):
                mean, sd = acc["mean"], acc["sd"]
            else:
                mean, sd = acc, v["cv_sd"]
            win = v["windows"]["mean"] if isinstance(v["windows"], dict) else v["windows"]
            sig = [
                _pct(v.get("by_signal", {}).get(n))
                for n in ("d", "heading_error", "a_y", "steering_rate")
            ]
            path = _pct(v.get("path"))
            if "path" in v and not isinstance(v["path"], dict):
                path = f"{100 * v['path']:.0f} +- {100 * v.get('path_cv_sd', 0.0):.0f}% (CV)"
            lines.append(
                f"| {_GEN_NAMES[k]} | **{path}** | {100 * mean:.1f}% | {100 * sd:.1f} | "
                f"{win:.0f} | " + " | ".join(sig) + " |"
            )
        lines += [
            "",
            "(The per-signal columns: the same classifier on that signal's four features "
            "alone; which part of the driving gives a policy away.)",
            "",
            "**What the classifier can and cannot tell.** The human model steers with "
            "high-frequency corrections (its steering rate's sample-to-sample change) that no "
            "deterministic controller makes, MPC or network: on the steering rate alone every "
            "policy is told apart at about 100%, and the all-feature accuracy with it. That "
            "says the hand on the wheel is not the human's, not that the car's path is not. "
            "The path accuracy (d, heading error and a_y, 12 features, the steering rate left "
            "out) is the headline: how the car moves in the lane. Its floor is the `human` "
            "row (his odd laps against his even laps); a policy at its floor drives a path "
            "the classifier cannot tell from the human's own.",
        ]
    return lines


__all__ = [
    "report_markdown",
]
