"""The benchmark's markdown summary (``benchmarks/bench_layer.md``) from its rows."""

from __future__ import annotations

import math

from ..tables import fmt
from .problem import BACKENDS


# ------------------------------------------------------------------------------- the summary
def _fmt(x, digits: int = 3) -> str:
    return fmt(x, digits)


def _cell(rows, backend, batch, horizon):
    for r in rows:
        if r["backend"] == backend and r["batch"] == batch and r["horizon"] == horizon:
            return r
    return None


def _total(r) -> float | None:
    if r is None or r.get("forward_ms") is None or r.get("backward_ms") is None:
        return None
    return r["forward_ms"] + r["backward_ms"]


def summarize(rows: list[dict]) -> str:
    """Markdown table of the rows plus the headline ratios (batch 128, N = 20)."""
    grid = [r for r in rows if r["backend"] in BACKENDS]
    grid.sort(key=lambda r: (r["horizon"], r["batch"], BACKENDS.index(r["backend"])))
    out = [_grid_table(grid), ""]
    out += _headline_lines(rows, grid)
    cl = next((r for r in rows if r["backend"] == "kkt-closed-loop-step"), None)
    out += _loop_lines(rows, cl)
    out += _declared_lines(rows, cl)
    out += _other_lines(rows)
    return "\n".join(out)


def _grid_table(grid: list[dict]) -> str:
    """The markdown table of the grid's rows."""
    lines = [
        "| backend | batch | N | forward ms | backward ms | fwd+bwd ms | grad rel. err | "
        "repeats | active-lane elems |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in grid:
        total = _total(r)
        err = r.get("error")
        label = r["backend"] + (f" (eps {r['eps']:g})" if "eps" in r else "")
        lines.append(
            f"| {label} | {r['batch']} | {r['horizon']} | {_fmt(r['forward_ms'])} | "
            f"{_fmt(r['backward_ms'])} | {_fmt(total)} | "
            f"{_fmt(r['grad_rel_err'], 2) if not err else 'error: ' + err[:60]} | "
            f"{r.get('repeats', '-')} | {r.get('n_active_lane', '-')} |"
        )
    return "\n".join(lines)


def _headline_lines(rows: list[dict], grid: list[dict]) -> list[str]:
    """The headline ratios at batch 128 (or the largest), N = 20 (or the longest), and the
    scaling in batch and horizon."""
    out: list[str] = []
    batches = sorted({r["batch"] for r in grid})
    horizons = sorted({r["horizon"] for r in grid})
    bh = (128 if 128 in batches else max(batches)) if batches else None
    nh = 20 if 20 in horizons else (horizons[-1] if horizons else None)
    if bh is None:
        return out
    kkt = _cell(rows, "kkt", bh, nh)
    kt = _total(kkt)
    out.append(f"Headline (batch {bh}, N = {nh}):")
    for peer in (
        "cvxpylayers",
        "osqp.nn.torch",
        "proxsuite",
        "qpth",
        "kkt-daqp",
        "kkt-osqp",
        "kkt-torch",
    ):
        pr = _cell(rows, peer, bh, nh)
        pt = _total(pr)
        if pt is not None and kt:
            eps = f" at eps {pr['eps']:g}" if "eps" in pr else ""
            out.append(
                f"- (forward+backward) {peer}{eps} / kkt: {pt / kt:.2f}x "
                f"({pt:.1f} ms vs {kt:.1f} ms)"
            )
        elif pr is not None and pr.get("error"):
            out.append(f"- {peer} failed: {pr['error'][:120]}")
    if kkt is not None and kkt.get("grad_rel_err") is not None:
        out.append(f"- kkt grad_rel_err: {kkt['grad_rel_err']:.2g}")
    big = max(batches)
    if big > bh:
        for name in ("kkt", "kkt-torch"):
            a, b = _total(_cell(rows, name, bh, nh)), _total(_cell(rows, name, big, nh))
            if a and b:
                out.append(
                    f"- {name} per element: batch {big} {1e3 * b / big:.1f} us vs "
                    f"batch {bh} {1e3 * a / bh:.1f} us"
                )
    out.append(f"- forward+backward vs N at batch {bh}:")
    for name in ("kkt", "kkt-daqp", "cvxpylayers", "osqp.nn.torch", "proxsuite"):
        ts = [(n, t) for n in horizons if (t := _total(_cell(rows, name, bh, n))) is not None]
        if len(ts) >= 2:
            (n0, t0), (n1, t1) = ts[0], ts[-1]
            slope = math.log(t1 / t0) / math.log(n1 / n0)
            pts = ", ".join(f"N={n}: {t:.1f} ms" for n, t in ts)
            out.append(f"  - {name}: {pts} (log-log slope {slope:.2f}; 1 = linear)")
    return out


def _loop_lines(rows: list[dict], cl: dict | None) -> list[str]:
    """Headlines of the closed-loop step (``cl``) and of the kinematic car."""
    out: list[str] = []
    if cl is not None:
        warm = cl.get("warm_active_set_share")
        out.append(
            f"- closed-loop step (kkt, B=1, N=20, warm RTI, no_grad): median "
            f"{cl['forward_ms']:.2f} ms, p90 {cl['p90_ms']:.2f} ms over {cl['steps']} "
            f"steps (first call {cl['first_call_ms']:.1f} ms)"
            + (
                f"; solved by the shifted active set alone: {100 * warm:.0f}% of steps"
                if warm is not None
                else ""
            )
        )
    kc = next((r for r in rows if r["backend"] == "kinematic-car"), None)
    if kc is not None:
        out.append(
            f"- second instance (kinematic car, default Jacobians, B={kc['batch']}, "
            f"N={kc['horizon']}): forward {kc['forward_ms']:.1f} ms + backward "
            f"{kc['backward_ms']:.1f} ms"
        )
    return out


def _other_lines(rows: list[dict]) -> list[str]:
    """Headlines of the plant step, of sparse vs condensed OSQP and of the training steps."""
    out: list[str] = []
    ps = next((r for r in rows if r["backend"] == "plant-step"), None)
    if ps is not None:
        out.append(f"- plant step (NonlinearPlant, B=1, no_grad): median {ps['forward_ms']:.2f} ms")
    svc = next((r for r in rows if r["backend"] == "osqp-sparse-vs-condensed"), None)
    if svc is not None:
        ratio = svc["sparse_solve_ms"] / svc["condensed_solve_ms"]
        out.append(
            f"- single QP N=20, OSQP warm update+solve (eps {svc['eps']:g}): sparse "
            f"({svc['sparse_vars']} vars, {svc['sparse_rows']} rows) "
            f"{svc['sparse_solve_ms']:.3f} ms ({svc['sparse_osqp_iters']:g} iters) vs condensed "
            f"({svc['condensed_vars']} vars, {svc['condensed_rows']} rows) "
            f"{svc['condensed_solve_ms']:.3f} ms ({svc['condensed_osqp_iters']:g} iters; "
            f"{ratio:.1f}x); DAQP condensed {svc['condensed_daqp_ms']:.3f} ms; torch condensing "
            f"{svc['condense_torch_ms']:.2f} ms; max solution diff "
            f"{svc['max_solution_diff']:.1e}"
        )
    steps = {r["backend"]: r for r in rows if r["backend"].startswith("train-step-")}
    if steps:
        parts = [f"{k[len('train-step-') :]} {r['step_ms'] / 1e3:.2f} s" for k, r in steps.items()]
        first = next(iter(steps.values()))
        line = (
            f"- MPC-BCO training step (batch {first['batch']}, T = {first['rollout_steps']}, "
            f"BPTT from step {first['bptt_from_step']}): " + ", ".join(parts)
        )
        if "train-step-kkt" in steps and "train-step-cvxpylayers" in steps:
            ratio = steps["train-step-cvxpylayers"]["step_ms"] / steps["train-step-kkt"]["step_ms"]
            line += f" (cvxpylayers / kkt: {ratio:.1f}x)"
        out.append(line)
    return out


def _declared_lines(rows: list[dict], cl: dict | None) -> list[str]:
    """Headlines of the declared problems' rows and of the whole-map gradient rows."""
    by = {r["backend"]: r for r in rows}
    out = []
    for case in ("pendulum", "kinematic-car"):
        parts = []
        for jac, label in (("casadi", "CasADi Jacobians"), ("torch", "torch.func"), ("nlp", "")):
            r = by.get(f"declared-step-{case}-{jac}")
            if r is not None:
                name = label or r.get("solver", "NLP")
                parts.append(f"{name} {r['median_ms']:.2f} ms (p90 {r['p90_ms']:.2f})")
        if parts:
            line = f"- declared {case}, closed-loop step (B=1, warm, no_grad): " + "; ".join(parts)
            fast = by.get(f"declared-step-{case}-casadi")
            if fast is not None and cl is not None:
                line += f"; {fast['median_ms'] / cl['forward_ms']:.2f}x the paper model's step"
            out.append(line)
    out += _fwd_bwd_lines(rows)
    grads = [r for r in rows if r["backend"].startswith("grad-")]
    if grads:
        out.append("- gradients of the whole map (grad='map') vs the QP's (grad='qp'):")
    for r in grads:
        t = _total(r)
        timing = f"{t:.1f} ms fwd+bwd, " if t is not None else ""
        nlp = r.get("grad_rel_err_vs_nlp")
        out.append(
            f"  - {r['backend']} (B={r['batch']}): {timing}rel. error vs central differences "
            f"of the layer {r['grad_rel_err']:.1e}"
            + (f", vs NLPMPC {nlp:.1e}" if nlp is not None else "")
        )
    return out


def _per_element_stage(r) -> float | None:
    """Forward + backward per batch element and stage of the horizon [us]."""
    t = _total(r)
    return None if t is None else 1e3 * t / (r["batch"] * r["horizon"])


def _fwd_bwd_lines(rows: list[dict]) -> list[str]:
    """The ``declared-fwd-bwd`` rows, each per element and stage against the paper model's
    (the grid's ``kkt`` row at the same batch, N = 20) where the grid has it."""
    fb = [r for r in rows if r["backend"].startswith("declared-fwd-bwd-")]
    paper = {b: _per_element_stage(_cell(rows, "kkt", b, 20)) for b in {r["batch"] for r in fb}}
    out = [
        f"- the paper model (kkt, B={b}, N=20): {us:.1f} us per element and stage "
        "(forward+backward)"
        for b, us in sorted(paper.items())
        if us is not None
    ]
    for r in fb:
        line = (
            f"- {r['backend'][len('declared-fwd-bwd-') :]} B={r['batch']} N={r['horizon']}: "
            f"forward {r['forward_ms']:.2f} ms + backward {r['backward_ms']:.2f} ms"
        )
        us = r.get("us_per_element_stage")
        if us is not None:
            ref = paper.get(r["batch"])
            line += f" ({us:.1f} us per element and stage" + (
                f", {us / ref:.2f}x the paper model's)" if ref else ")"
            )
        if r.get("soft_over_hard") is not None:
            line += f"; soft / hard {r['soft_over_hard']:.2f}x"
        out.append(line)
    return out


__all__ = [
    "summarize",
]
