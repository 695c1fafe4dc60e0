"""Draw the figure of docs/how-it-works.md: the path of one layer call, forward and backward.

``python docs/draw_how_it_works.py [OUT.svg]`` (default ``docs/assets/how-it-works.svg``). The
SVG is written deterministically (text kept as text, no date, fixed ids), so running this again
gives the committed file byte for byte; ``tests/test_docs.py`` checks that it does.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "assets" / "how-it-works.svg"

# (title, module, two lines of what happens there)
STAGES = (
    ("declaration", "mpc.problem", "MPCProblem: F, costs,", "rows, parameters"),
    ("linearization", "mpc.linearize", "A, B, c at (xbar, ubar)", "H_x, H_u of the rows h"),
    ("condensing", "mpc.condense", "x = z + G U", "QP data H, g, C, l, u"),
    ("QP", "mpc.backends", "DAQP (default), OSQP,", "torch IPM, qpsolvers"),
    ("certification", "mpc.polish", "active set, polish:", "KKT point certified"),
)


def draw(out: Path) -> Path:
    """Write the figure to ``out`` (SVG) and return the path."""
    plt.rcParams.update({"svg.hashsalt": "lmpcil-how-it-works", "svg.fonttype": "none"})
    fig, ax = plt.subplots(figsize=(12.0, 4.0))
    ax.set_xlim(0.0, 12.0)
    ax.set_ylim(-0.2, 3.8)
    ax.axis("off")
    width, height, gap, y0 = 1.9, 1.25, 0.3, 1.7
    centers = []
    for i, (title, module, line1, line2) in enumerate(STAGES):
        x = 0.25 + i * (width + gap)
        ax.add_patch(
            FancyBboxPatch(
                (x, y0),
                width,
                height,
                boxstyle="round,pad=0.02,rounding_size=0.08",
                facecolor="#e8eef7" if i else "#f3f3f3",
                edgecolor="#35557a",
                linewidth=1.2,
            )
        )
        cx = x + width / 2
        centers.append(cx)
        ax.text(cx, y0 + 1.0, title, ha="center", va="center", fontsize=11, weight="bold")
        ax.text(cx, y0 + 0.74, module, ha="center", va="center", fontsize=8, family="monospace")
        ax.text(cx, y0 + 0.44, line1, ha="center", va="center", fontsize=8)
        ax.text(cx, y0 + 0.2, line2, ha="center", va="center", fontsize=8)
        if i:
            ax.add_patch(
                FancyArrowPatch(
                    (x - gap + 0.02, y0 + height / 2),
                    (x - 0.02, y0 + height / 2),
                    arrowstyle="-|>",
                    mutation_scale=12,
                    color="#35557a",
                )
            )
    right = 0.25 + len(STAGES) * (width + gap) - gap
    ax.add_patch(
        FancyArrowPatch(
            (right + 0.02, y0 + height / 2),
            (right + 0.4, y0 + height / 2),
            arrowstyle="-|>",
            mutation_scale=12,
            color="#35557a",
        )
    )
    ax.text(right + 0.45, y0 + height / 2, "u, x, info", va="center", fontsize=9)
    # the linearization point of the next iteration (SQP) or call (warm start)
    ax.add_patch(
        FancyArrowPatch(
            (centers[4], y0 + height + 0.02),
            (centers[1], y0 + height + 0.02),
            connectionstyle="arc3,rad=0.18",
            arrowstyle="-|>",
            mutation_scale=12,
            color="#7a7a7a",
            linestyle="--",
        )
    )
    ax.text(
        (centers[1] + centers[4]) / 2,
        y0 + height + 0.78,
        "SQP: re-linearize at the answer; closed loop: warm=result (shifted by one stage)",
        ha="center",
        fontsize=8,
        color="#555555",
    )
    # the backward pass
    yb = 0.75
    ax.add_patch(
        FancyArrowPatch(
            (centers[4], y0 - 0.05),
            (0.9, yb),
            connectionstyle="angle,angleA=-90,angleB=180,rad=0",
            arrowstyle="-|>",
            mutation_scale=12,
            color="#a0522d",
        )
    )
    ax.text(0.25, yb, "theta, x0", ha="left", va="center", fontsize=9, color="#a0522d")
    ax.text(
        centers[4] + 0.1,
        yb + 0.35,
        "backward: one KKT solve on the active set",
        ha="left",
        fontsize=8,
        color="#a0522d",
    )
    ax.text(
        (centers[0] + centers[4]) / 2,
        yb - 0.35,
        "dL/d(H, g, C, l, u) -> through condensing and linearization by autograd"
        " -> dL/dtheta, dL/dx0\n"
        '(grad="qp": linearization point held constant; grad="map": its dependence included)',
        ha="center",
        va="center",
        fontsize=8,
        color="#a0522d",
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="svg", metadata={"Date": None}, bbox_inches="tight")
    plt.close(fig)
    return out


if __name__ == "__main__":
    draw(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT)
