"""Human-likeness beyond distance: can a classifier tell a policy's driving from the human's?

A squared distance to one demonstrated trajectory says how close a policy stays to the human's
path, not whether it drives like him. :func:`discriminator_accuracy` trains a small classifier
(L2-regularised logistic regression) to tell the human's 10 s windows from a policy's and
scores it by cross-validated, held-out accuracy: 0.5 means indistinguishable, 1.0 means
always told apart.

Features of a window (:func:`window_features`): for each of four signals, the lateral offset
``d``, the heading error, the lateral acceleration ``a_y`` and the steering rate, its mean,
standard deviation, largest magnitude and the RMS of its sample-to-sample change (16 numbers),
standardised with the training folds' statistics. The policy's windows are driven in closed
loop from the starts of the human's (:func:`human_likeness`); a human window and the policy's
window from the same start are kept in the same fold, so location alone cannot separate them.
The same classifier on each signal's four features alone (``by_signal``) says which signal
gives a policy away: the path (``d``, heading error), the car's response (``a_y``) or the
steering itself; on the path's twelve (``path``: ``d``, heading error and ``a_y``, without the
steering rate) it says whether the car's motion, rather than the hand on the wheel, tells them
apart. The human model's steering carries high-frequency corrections that no deterministic
controller makes, so the all-feature accuracy is near 100% for every policy through the
steering rate alone; the path accuracy is the one that separates the policies.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import InvalidInputError
from ..metrics import lateral_acceleration_frenet
from ..paper import DT, TH, VY, D, R
from ..vehicle import VehicleParams

#: The signals of a window and the statistics taken of each (:func:`window_features`).
SIGNALS = ("d", "heading_error", "a_y", "steering_rate")
STATISTICS = ("mean", "sd", "max_abs", "rms_change")


def window_features(d, heading, a_y, steering_rate) -> np.ndarray:
    """The ``(n, 16)`` features of ``n`` windows of four signals, each ``(n, T)`` (the steering
    rate may be one sample shorter)."""
    feats = []
    for sig in (d, heading, a_y, steering_rate):
        x = np.asarray(sig, dtype=np.float64)
        if x.ndim != 2:
            raise InvalidInputError(f"each signal must be (windows, samples), got {x.shape}")
        feats += [
            x.mean(axis=1),
            x.std(axis=1),
            np.abs(x).max(axis=1),
            np.sqrt(np.mean(np.diff(x, axis=1) ** 2, axis=1)),
        ]
    return np.stack(feats, axis=1)


def _fit_logistic(x: np.ndarray, y: np.ndarray, ridge: float, iters: int = 50) -> np.ndarray:
    """L2-regularised logistic regression by Newton's method; returns ``(w, b)`` stacked."""
    xa = np.hstack([x, np.ones((x.shape[0], 1))])
    w = np.zeros(xa.shape[1])
    reg = np.full(xa.shape[1], ridge)
    reg[-1] = 0.0  # the bias is not regularised
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-np.clip(xa @ w, -30, 30)))
        grad = xa.T @ (p - y) + reg * w
        hess = (xa * (p * (1 - p))[:, None]).T @ xa + np.diag(reg) + 1e-9 * np.eye(xa.shape[1])
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w


def discriminator_accuracy(
    human: np.ndarray,
    other: np.ndarray,
    folds: int = 5,
    repeats: int = 10,
    ridge: float = 1.0,
    seed: int = 0,
    paired: bool = True,
) -> dict:
    """Cross-validated accuracy of a logistic regression telling ``human`` windows (features
    ``(n, k)``) from ``other`` windows (``(m, k)``).

    ``paired``: ``human[i]`` and ``other[i]`` start at the same place (``n == m``) and go to
    the same fold. ``repeats`` shuffles of the folds; returns ``{"accuracy": mean over the
    repeats, "sd": their sd, "per_repeat": [...], "windows": n + m}``.
    """
    human = np.asarray(human, dtype=np.float64)
    other = np.asarray(other, dtype=np.float64)
    if human.ndim != 2 or other.ndim != 2 or human.shape[1] != other.shape[1]:
        raise InvalidInputError(
            f"features must be (windows, k) with the same k, got {human.shape} and {other.shape}"
        )
    if paired and human.shape[0] != other.shape[0]:
        raise InvalidInputError(
            f"paired windows need as many of each, got {human.shape[0]} and {other.shape[0]}"
        )
    if not np.all(np.isfinite(human)) or not np.all(np.isfinite(other)):
        raise InvalidInputError("features must be finite")
    n_groups = human.shape[0] if paired else human.shape[0] + other.shape[0]
    if n_groups < folds:
        raise InvalidInputError(f"need at least {folds} windows (or pairs), got {n_groups}")
    x = np.vstack([human, other])
    y = np.concatenate([np.zeros(human.shape[0]), np.ones(other.shape[0])])
    groups = np.concatenate([np.arange(human.shape[0])] * 2) if paired else np.arange(x.shape[0])
    rng = np.random.default_rng(seed)
    accs = []
    for _ in range(repeats):
        fold_of = rng.permutation(n_groups) % folds
        correct = 0
        for f in range(folds):
            test = fold_of[groups] == f
            train = ~test
            mu = x[train].mean(axis=0)
            sd = x[train].std(axis=0)
            sd[sd < 1e-12] = 1.0
            w = _fit_logistic((x[train] - mu) / sd, y[train], ridge)
            z = np.hstack([(x[test] - mu) / sd, np.ones((int(test.sum()), 1))]) @ w
            correct += int(np.sum((z > 0) == (y[test] == 1)))
        accs.append(correct / x.shape[0])
    arr = np.asarray(accs)
    return {
        "accuracy": float(arr.mean()),
        "sd": float(arr.std(ddof=1)) if repeats > 1 else 0.0,
        "per_repeat": [float(a) for a in arr],
        "windows": int(x.shape[0]),
    }


def human_windows(laps, track, window_s: float = 10.0):
    """Non-overlapping ``window_s`` windows of ``laps``: their starts ``(n, 6)`` and features
    ``(n, 16)``."""
    from ..human import WindowDataset
    from .evaluation import _human_ay

    ds = WindowDataset(laps, window_s=window_s, stride_s=window_s, track=track)
    items = [ds[i] for i in range(len(ds))]
    if not items:
        raise InvalidInputError("no complete window in the selected laps")
    x = np.stack([it["x"].numpy() for it in items])
    u = np.stack([it["u"].numpy() for it in items])
    feats = window_features(x[..., D], x[..., TH], _human_ay(items, DT), u)
    return torch.stack([it["x"][0] for it in items]), feats


def human_likeness(
    policy,
    kind: str,
    dataset,
    track,
    laps: list[int],
    plant="commonroad",
    seed: int = 0,
) -> dict:
    """The discriminator accuracy of ``policy`` (experiment ``kind``) against the human of
    ``dataset`` on ``laps``: the policy drives 10 s in closed loop from the start of each
    non-overlapping 10 s window of the human's, on ``plant``; see
    :func:`discriminator_accuracy`. The steering rate of the policy is its command, clipped to
    the car's rate limits (the human's never exceeds them). ``plant``: a plant's name,
    ``"auto"`` (the car of ``dataset``'s ``meta.json``), a car file or a
    :class:`~lmpcil.vehicle.Plant` object on ``track``
    (:func:`~lmpcil.vehicle.resolve_plant`)."""
    from ..vehicle import resolve_plant
    from .evaluation import closed_loop_eval
    from .settings import select_laps

    x0, human = human_windows(select_laps(dataset, laps), track)
    car = resolve_plant(plant, track, meta=getattr(dataset, "meta", None))
    steps = round(10.0 / DT)
    states, _, u = closed_loop_eval(policy, car, x0, steps, dataset.lane_width, return_inputs=True)
    lo, hi = getattr(car, "rate_limits", (-np.inf, np.inf))
    st = states.numpy()
    # a_y by the same estimator as the human's (lmpcil.metrics.lateral_acceleration_frenet of
    # the states), so the classes differ by the driving, not by how a_y is measured
    ay = lateral_acceleration_frenet(st[..., VY], st[..., R], VehicleParams().vx, DT)
    feats = window_features(st[..., D], st[..., TH], ay, np.clip(u.numpy(), lo, hi))
    return _with_signals(human, feats, seed)


#: The signals of the path (:data:`SIGNALS` without the steering rate): where the car goes
#: and how it feels, not how the wheel is turned.
PATH_SIGNALS = ("d", "heading_error", "a_y")


def _with_signals(human: np.ndarray, other: np.ndarray, seed: int) -> dict:
    """:func:`discriminator_accuracy` on all 16 features, on the path's 12 (``path``: the
    signals of :data:`PATH_SIGNALS`, with its ``path_sd`` over the CV shuffles), and on each
    signal's 4 alone (``by_signal``: which signal gives the policy away)."""
    res = discriminator_accuracy(human, other, seed=seed)
    k = len(STATISTICS)
    cols = [i * k + j for i, sig in enumerate(SIGNALS) if sig in PATH_SIGNALS for j in range(k)]
    path = discriminator_accuracy(human[:, cols], other[:, cols], seed=seed)
    res["path"], res["path_sd"] = path["accuracy"], path["sd"]
    res["by_signal"] = {
        sig: discriminator_accuracy(
            human[:, i * k : (i + 1) * k], other[:, i * k : (i + 1) * k], seed=seed
        )["accuracy"]
        for i, sig in enumerate(SIGNALS)
    }
    return res


def human_vs_human(dataset, track, laps_a: list[int], laps_b: list[int], seed: int = 0) -> dict:
    """The discriminator accuracy between two disjoint sets of the human's laps (the floor a
    policy can reach: about 0.5 where his laps are alike; D2's synthetic driver scores about
    0.63, his laps differ); windows paired by their order within the laps."""
    from .settings import select_laps

    if set(laps_a) & set(laps_b):
        raise InvalidInputError(f"the two sets of laps must be disjoint, got {laps_a} and {laps_b}")
    _, a = human_windows(select_laps(dataset, laps_a), track)
    _, b = human_windows(select_laps(dataset, laps_b), track)
    n = min(a.shape[0], b.shape[0])
    return _with_signals(a[:n], b[:n], seed)


__all__ = [
    "PATH_SIGNALS",
    "SIGNALS",
    "STATISTICS",
    "discriminator_accuracy",
    "human_likeness",
    "human_vs_human",
    "human_windows",
    "window_features",
]
