"""Track.track_frenet (the simulators' NumPy projection) against Track.to_frenet."""

from __future__ import annotations

import numpy as np
import torch

from lmpcil.road import Segment, Track
from lmpcil.road.layouts import load_track


def _cars(track, n, seed, s_hi=None):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.0, s_hi or track.length, n)
    d = rng.uniform(-4.0, 4.0, n)
    th = rng.uniform(-0.5, 0.5, n)
    x, y, psi = (v.numpy() for v in track.to_cartesian(s, d, th))
    return x, y, psi, s + rng.uniform(-5.0, 5.0, n)


def test_closed_lap_agrees_with_to_frenet():
    track = load_track()
    x, y, psi, guess = _cars(track, 200, 0)
    s, d, th = track.track_frenet(x, y, psi, guess)
    st, dt, tht = track.to_frenet(
        torch.as_tensor(x), torch.as_tensor(y), torch.as_tensor(psi), s_guess=torch.as_tensor(guess)
    )
    np.testing.assert_allclose(s, st.detach().numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(d, dt.detach().numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(th, tht.detach().numpy(), rtol=0, atol=1e-9)


def test_open_road_agrees_including_past_its_ends():
    track = Track(
        [
            Segment("arc", 30.0, 0.01, 0.01),
            Segment("clothoid", 20.0, 0.01, 0.0),
            Segment("straight", 40.0, 0.0, 0.0),
            Segment("clothoid", 25.0, 0.0, -0.02),
            Segment("arc", 35.0, -0.02, -0.02),
        ],
        name="road",
        closed=False,
    )
    for hi in (None, track.length + 30.0):  # inside, then some cars past the end
        x, y, psi, guess = _cars(track, 50, 1, s_hi=hi)
        s, d, th = track.track_frenet(x, y, psi, guess)
        st, dt, _ = track.to_frenet(x, y, psi, s_guess=guess)
        np.testing.assert_allclose(s, st.detach().numpy(), atol=1e-9)
        np.testing.assert_allclose(d, dt.detach().numpy(), atol=1e-9)
