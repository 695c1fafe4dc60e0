"""Stress ladders: every stress at four sizes, up to and past where a policy fails.

The generalization table (:mod:`lmpcil.studies.conditions`) runs each stress at one size,
chosen to be drivable; it never finds a policy's margin. A :class:`Ladder` runs one stress at
four sizes, from mild to past what the lane, the tires or the car allow, and
:func:`breaking_points` reports, per policy, the first size (in the ladder's order) at which it
leaves the lane or its QP becomes infeasible, or that it holds to the largest.

The sizes were chosen from physics before any run, never tuned on results:

===============  ==========================================================================
``displaced``    start offsets 0.5, 1, 2, 3 m with 1.5, 3, 6, 9 deg heading errors (3 deg
                 per metre, the four sign combinations in turn): D1's lane half-width is
                 2.25 m and a car is 1.7 m wide, so 2 m with 6 deg heads for the edge at
                 1.5 m/s from 0.25 m inside it, and 3 m starts outside D1's lane
``narrow-lane``  the lane 0.5, 1, 1.5, 2 m narrower (D1 4.5 -> 4, 3.5, 3, 2.5 m; D2 8 -> 6 m):
                 the human's D1 drives reach 1.41 m from the centre, so D1 lanes below 2.82 m
                 are narrower than his own excursions, and 2.5 m is a car's width plus 0.4 m
``low-friction`` tire friction x 0.8, 0.6, 0.45, 0.3 (CommonRoad's p_dy1 = 1.05): a friction
                 circle of 8.2, 6.2, 4.6, 3.1 m/s^2 against 2.8 m/s^2 the lap needs at
                 50 km/h; 0.3 leaves 10% for the corrections
``cross-slope``  2.5, 5, 10, 15 % to the right (0.25, 0.49, 0.98, 1.45 m/s^2): roads are built
                 with 2-7 %, 15 % is past any highway's superelevation
``sensor-noise`` white noise of sd (0.05 m, 0.5 deg), (0.1 m, 1 deg), (0.2 m, 2 deg),
                 (0.4 m, 4 deg) on the observed d and heading error: a lane camera reports d
                 to about 0.1 m, 0.4 m is a car's width in four sd
``wind-gust``    a 1 s lateral push to the right from t = 5 s of 0.5, 1, 2, 3 m/s^2 on every
                 mass of the multi-body car: a 20 m/s crosswind on a 4 m^2 side (drag
                 coefficient about 1) is about 0.8 m/s^2 on a 1.2 t car, 3 m/s^2 a 38 m/s gust
``speed``        40, 60, 70, 80 km/h (the data's 50 km/h the nominal): the MPC's model at the
                 new speed, its reference in metres unchanged, the lap's 2.8 m/s^2 at
                 50 km/h becomes 1.8, 4.0, 5.5, 7.2 m/s^2 (dry friction about 10)
===============  ==========================================================================

The nominal condition is every ladder's size 0 (the generalization table's ``nominal``); the
generalization table's ``displaced``, ``narrow-lane``, ``low-friction``, ``cross-slope`` and
``sensor-noise`` are these ladders' sizes 1 m, 1 m, 0.6, 5 % and (0.1 m, 1 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InvalidInputError
from .conditions import Condition

_DEG = math.pi / 180.0
_G = 9.81


def _displaced(a: float) -> Condition:
    h = 3.0 * a * _DEG
    return Condition(
        f"displaced-{a:g}m",
        f"starts moved by +-{a:g} m laterally and +-{3 * a:g} deg in heading",
        "",
        start_offsets=((a, h), (-a, -h), (a, -h), (-a, h)),
    )


def _slope(pct: float) -> Condition:
    return Condition(
        f"cross-slope-{pct:g}%",
        f"a {pct:g}% cross-slope to the right",
        "",
        lateral_accel=-_G * math.sin(math.atan(pct / 100.0)),
    )


@dataclass(frozen=True)
class Ladder:
    """One stress at increasing sizes: ``sizes`` (numbers, in the ladder's order, in
    ``unit``), their :class:`Condition` each, and ``why`` the sizes are these (from physics)."""

    stress: str
    unit: str
    sizes: tuple[float, ...]
    conditions: tuple[Condition, ...]
    why: str

    def __post_init__(self) -> None:
        if len(self.sizes) != len(self.conditions) or len(self.sizes) < 4:
            raise InvalidInputError(
                f"ladder {self.stress!r}: needs four or more sizes, each with its condition"
            )

    def labels(self) -> list[str]:
        """The sizes as the results' keys (``"0.5"``, ``"60"``)."""
        return [f"{v:g}" for v in self.sizes]


#: The stress ladders of the reproduction, in the breaking-point table's order.
LADDERS: dict[str, Ladder] = {
    lad.stress: lad
    for lad in (
        Ladder(
            "displaced",
            "m (and 3 deg per m)",
            (0.5, 1.0, 2.0, 3.0),
            tuple(_displaced(a) for a in (0.5, 1.0, 2.0, 3.0)),
            "D1's half-width 2.25 m; 3 m starts outside it",
        ),
        Ladder(
            "narrow-lane",
            "m narrower",
            (0.5, 1.0, 1.5, 2.0),
            tuple(
                Condition(f"narrow-{n:g}m", f"the lane {n:g} m narrower", "", lane_narrowing=n)
                for n in (0.5, 1.0, 1.5, 2.0)
            ),
            "the human's D1 excursions need 2.82 m; D1 at 2.5 m is narrower",
        ),
        Ladder(
            "low-friction",
            "x friction",
            (0.8, 0.6, 0.45, 0.3),
            tuple(
                Condition(f"friction-{f:g}", f"tire friction x {f:g}", "", friction_scale=f)
                for f in (0.8, 0.6, 0.45, 0.3)
            ),
            "friction circle 8.2 to 3.1 m/s^2 against the lap's 2.8",
        ),
        Ladder(
            "cross-slope",
            "% to the right",
            (2.5, 5.0, 10.0, 15.0),
            tuple(_slope(p) for p in (2.5, 5.0, 10.0, 15.0)),
            "roads 2-7 %; 15 % past any superelevation",
        ),
        Ladder(
            "sensor-noise",
            "m sd on d (and 10 deg per m on heading)",
            (0.05, 0.1, 0.2, 0.4),
            tuple(
                Condition(
                    f"noise-{n:g}m",
                    f"noise sd {n:g} m on d, {10 * n:g} deg on heading",
                    "",
                    noise=(n, 10 * n * _DEG),
                )
                for n in (0.05, 0.1, 0.2, 0.4)
            ),
            "a lane camera reports d to about 0.1 m",
        ),
        Ladder(
            "wind-gust",
            "m/s^2 for 1 s, to the right",
            (0.5, 1.0, 2.0, 3.0),
            tuple(
                Condition(
                    f"gust-{a:g}",
                    f"a {a:g} m/s^2 lateral gust to the right for 1 s from t = 5 s",
                    "",
                    gust_accel=-a,
                )
                for a in (0.5, 1.0, 2.0, 3.0)
            ),
            "a 20 m/s crosswind is about 0.8 m/s^2 on a 1.2 t car",
        ),
        Ladder(
            "speed",
            "km/h",
            (40.0, 60.0, 70.0, 80.0),
            tuple(
                Condition(f"speed-{v:g}", f"{v:g} km/h", "", speed_kmh=v)
                for v in (40.0, 60.0, 70.0, 80.0)
            ),
            "the lap's 2.8 m/s^2 at 50 km/h is 7.2 at 80 (dry friction about 10)",
        ),
    )
}

#: The generalization table's conditions that are a ladder's size: ``condition -> (stress,
#: size label)``; the reproduction takes their rows from the ladder's run.
GEN_FROM_LADDER = {
    "displaced": ("displaced", "1"),
    "narrow-lane": ("narrow-lane", "1"),
    "low-friction": ("low-friction", "0.6"),
    "cross-slope": ("cross-slope", "5"),
    "sensor-noise": ("sensor-noise", "0.1"),
}


def get_ladder(stress: str) -> Ladder:
    """The ladder of ``stress`` (a clear error listing the stresses otherwise)."""
    try:
        return LADDERS[stress]
    except KeyError:
        raise InvalidInputError(
            f"unknown stress ladder {stress!r}; expected one of {', '.join(LADDERS)}"
        ) from None


def groups(ladder: Ladder) -> list[list[int]]:
    """The sizes of ``ladder`` that run as one batch (the same :attr:`Condition.shared`:
    starts and noise only), as lists of indices, in order."""
    out: dict[tuple, list[int]] = {}
    for i, c in enumerate(ladder.conditions):
        out.setdefault(c.shared, []).append(i)
    return list(out.values())


def evaluate_ladder(policy, kind: str, stress: str, dataset, track, settings, **options):
    """``{size label: (metrics, human)}``: :func:`~lmpcil.studies.conditions.evaluate_conditions`
    of ``policy`` at every size of the ladder ``stress`` (sizes that differ only in starts or
    noise as one batch); ``options`` as :func:`~lmpcil.studies.conditions.evaluate_condition`'s
    (``laps``, ``windows``, ``plant``, ``seed``, ``soft``)."""
    from .conditions import evaluate_conditions

    ladder = get_ladder(stress)
    labels = ladder.labels()
    out: dict = {}
    for idx in groups(ladder):
        conds = [ladder.conditions[i] for i in idx]
        res = evaluate_conditions(policy, kind, conds, dataset, track, settings, **options)
        for i, r in zip(idx, res, strict=True):
            out[labels[i]] = r
    return {k: out[k] for k in labels}


def _value(v) -> float:
    """A number or the mean of ``{"mean", "sd"}``."""
    return float(v["mean"] if isinstance(v, dict) else v)


def _sd(v) -> float:
    return float(v["sd"]) if isinstance(v, dict) else 0.0


def fails(metrics: dict) -> bool:
    """A size at which a policy breaks: any sample outside the lane (in any seed: the mean
    over the seeds above 0) or any window whose QP stayed infeasible (the car frozen)."""
    return (
        _value(metrics.get("safety_violations", 0)) > 0 or _value(metrics.get("infeasible", 0)) > 0
    )


def breaking_points(ladders: dict) -> dict:
    """``{stress: {policy: size label | "holds"}}``: per ladder of results (``{stress: {size:
    {policy: metrics}}}``, ``results["ladders"]``) and policy, the first size in the ladder's
    order at which it :func:`fails`, or ``"holds"`` (to the largest size)."""
    out: dict = {}
    for stress, by_size in ladders.items():
        policies = [p for p in next(iter(by_size.values())) if not p.endswith("human")]
        row = {}
        for p in policies:
            row[p] = next((size for size, rows in by_size.items() if fails(rows[p])), "holds")
        out[stress] = row
    return out


def mpc_fails_where_bc_holds(
    ladders: dict, mpc: tuple[str, ...], bc: tuple[str, ...]
) -> list[dict]:
    """Every (stress, size, MPC policy) where a BC policy of ``bc`` of the same dataset holds
    and the MPC policy fails: the cases against the claim that the hard constraint holds
    wherever BC holds (empty: it does)."""
    out = []
    for stress, by_size in ladders.items():
        for size, rows in by_size.items():
            for p, b in zip(mpc, bc, strict=True):
                if p in rows and b in rows and not fails(rows[b]) and fails(rows[p]):
                    out.append({"stress": stress, "size": size, "policy": p, "bc": b})
    return out


def plot_ladder(results: dict, stress: str):
    """The figure of one ladder: samples outside the lane and imitation_sq against the size,
    a line per policy (mean over the seeds, the sd as error bars cut at 0; soft rows dashed,
    in their hard twin's colour)."""
    import matplotlib.pyplot as plt

    by_size = results["ladders"][stress]
    names = results.get("ladder_names", {})
    sizes = list(by_size)
    xs = [float(s) for s in sizes]
    policies = [p for p in next(iter(by_size.values())) if not p.endswith("human")]
    hard = [p for p in policies if not p.endswith("_soft")]
    cmap = plt.get_cmap("tab20")
    colour = {p: cmap(i % 20) for i, p in enumerate(hard)}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for ax, metric in zip(axes, ("safety_violations", "imitation_sq"), strict=True):
        for p in policies:
            ys = [_value(by_size[s][p][metric]) for s in sizes]
            es = [_sd(by_size[s][p][metric]) for s in sizes]
            low = [min(e, y) for e, y in zip(es, ys, strict=True)]  # nothing below 0
            soft = p.endswith("_soft")
            ax.errorbar(
                xs,
                ys,
                yerr=[low, es],
                fmt="--" if soft else "-",
                marker="o",
                ms=3,
                capsize=2,
                color=colour.get(p[: -len("_soft")] if soft else p),
                label=names.get(p, p),
            )
        unit = LADDERS[stress].unit if stress in LADDERS else ""
        ax.set_xlabel(f"{stress} [{unit}]")
        ax.set_ylabel(
            "samples outside the lane" if metric == "safety_violations" else "imitation_sq [m^2]"
        )
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0.0)
        ax.set_xticks(xs)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2, loc="upper left")
    rec = results.get("plants", {}).get("commonroad", {})
    car = (rec.get("params") or {}).get("vehicle") or rec.get("model", "the demonstrator's car")
    fig.suptitle(
        f"Stress ladder '{stress}' on {car} (multi-body)\n"
        f"test lap {results.get('test_laps')}, 8 windows per size, seeds {results.get('seeds')}, "
        f"data {results.get('data')}",
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def _cell(metrics: dict) -> str:
    """``violations / imitation_sq`` of one policy at one size (means over the seeds), with
    ``, F fb`` where steps fell back to soft rows and ``, I inf`` where windows stayed
    infeasible."""
    from .tables import fmt

    out = f"{fmt(metrics['safety_violations'], 3)} / {fmt(metrics['imitation_sq'], 3)}"
    fb = _value(metrics.get("fallback_steps", 0))
    inf = _value(metrics.get("infeasible", 0))
    if fb:
        out += f", {fb:.3g} fb"
    if inf:
        out += f", {inf:.3g} inf"
    return out


def ladder_lines(results: dict, names: dict | None = None) -> list[str]:
    """The REPORT's section: the breaking points, the claim checked against BC, and per
    ladder its table and figure (empty without ladders); ``names``: the policies' labels
    (the report's)."""
    ladders = results.get("ladders") or {}
    if not ladders:
        skipped = results.get("ladders_skipped")
        return ["", f"Stress ladders: not run ({skipped})."] if skipped else []
    labels = names or {}

    sizes = results.get("ladder_sizes", {})
    bp = results.get("breaking_points", {})
    policies = [p for p in next(iter(next(iter(ladders.values())).values())) if "human" not in p]
    lines = [
        "",
        "## Stress ladders: where each policy breaks (demonstrator's car)",
        "",
        "Each stress at four sizes chosen from physics before any run "
        "(`lmpcil.studies.ladders`), every policy driven from the starts of the same 8 "
        "seeded 10 s windows of test lap 10 on the multi-body car. **Breaking point**: the "
        "first size, in the ladder's order, with a sample outside the lane in any seed or a "
        "window whose QP stayed infeasible; `holds`: no failure up to the largest size. An "
        "MPC policy whose hard QP is infeasible at a step solves that step with soft lane "
        "rows (counted as `fb`, fallback steps); no MPC car is frozen.",
        "",
        "| stress | sizes | why these |",
        "|---|---|---|",
    ]
    for stress in ladders:
        info = sizes.get(stress, {})
        lines.append(
            f"| {stress} | {', '.join(info.get('sizes', list(ladders[stress])))} "
            f"{info.get('unit', '')} | {info.get('why', '')} |"
        )
    lines += ["", "### Breaking points", "", "| policy | " + " | ".join(ladders) + " |"]
    lines.append("|---|" + "---|" * len(ladders))
    for p in policies:
        lines.append(
            f"| {labels.get(p, p)} | "
            + " | ".join(str(bp.get(st, {}).get(p, "-")) for st in ladders)
            + " |"
        )
    bad = results.get("ladder_mpc_fails_where_bc_holds", [])
    lines += [""]
    if bad:
        lines.append(
            "Where an MPC policy fails and the BC policy of its dataset holds (stress, size, "
            "policy): "
            + "; ".join(
                f"{b['stress']} {b['size']}: {labels.get(b['policy'], b['policy'])}" for b in bad
            )
            + "."
        )
    else:
        lines.append(
            "Every MPC policy (hard and soft) holds at every size where the BC policy of its "
            "dataset holds."
        )
    first = [
        (st, p, b)
        for st in ladders
        for p, b in (("mpc_bco", "bc"), ("d2_mpc_bco", "d2_bc"))
        if _earlier(ladders[st], bp.get(st, {}).get(b), bp.get(st, {}).get(p))
    ]
    lines.append(
        "Stresses where BC breaks before MPC-BCO (same dataset): "
        + (
            ", ".join(
                f"{st} ({labels.get(b, b)} at {bp[st][b]}, {labels.get(p, p)} {bp[st][p]})"
                for st, p, b in first
            )
            if first
            else "none at these sizes"
        )
        + "."
    )
    for stress, by_size in ladders.items():
        cols = list(by_size)
        lines += [
            "",
            f"### Ladder: {stress} ({sizes.get(stress, {}).get('unit', '')})",
            "",
            "Samples outside the lane / imitation_sq [m^2] (mean over the seeds).",
            "",
            "| policy | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for p in policies:
            lines.append(
                f"| {labels.get(p, p)} | " + " | ".join(_cell(by_size[c][p]) for c in cols) + " |"
            )
        lines += ["", f"![ladder {stress}](ladder_{stress}.png)"]
    return lines


def _earlier(by_size: dict, a, b) -> bool:
    """Size label ``a`` comes before ``b`` in the ladder (``"holds"`` after every size)."""
    order = [*by_size, "holds"]
    return a in order and b in order and order.index(a) < order.index(b)


__all__ = [
    "GEN_FROM_LADDER",
    "LADDERS",
    "Ladder",
    "breaking_points",
    "evaluate_ladder",
    "fails",
    "get_ladder",
    "groups",
    "mpc_fails_where_bc_holds",
    "ladder_lines",
    "plot_ladder",
]
