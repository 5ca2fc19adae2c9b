"""The sonar error model's (restricted) likelihood: its exact gradient against finite
differences, with and without the linearised rest of the problem."""

from __future__ import annotations

import numpy as np
import pytest

from sonoptic.calibration.pipeline import _Fixed, _reml_objective


def _problem(seed: int, with_fixed: bool):
    rng = np.random.default_rng(seed)
    blocks, cols, jacs = [], [], []
    n_par = 30  # 6 shared (the transforms), then 6 per view (its plate pose)
    for k, n in enumerate((8, 10, 12, 6)):
        m = rng.normal(size=(n, n))
        c = m @ m.T / n + 0.1 * np.eye(n)
        g = rng.normal(size=(n, 6))
        r = rng.normal(size=n) * 2.0
        blocks.append((r, c, g))
        cols.append(6 + 6 * k + np.arange(6))
        jacs.append(rng.normal(size=(n, 6)))
    if not with_fixed:
        return blocks, None
    jc = rng.normal(size=(60, n_par))
    rc = rng.normal(size=60)
    fixed = _Fixed(jc.T @ jc + np.eye(n_par), jc.T @ rc, float(rc @ rc),
                   np.arange(n_par), cols, jacs)
    return blocks, fixed


@pytest.mark.parametrize("robust", [False, True], ids=["gaussian", "range-t"])
@pytest.mark.parametrize("with_fixed", [False, True], ids=["ml", "reml"])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_gradient_is_the_likelihoods_derivative(seed, with_fixed, robust):
    blocks, fixed = _problem(seed, with_fixed)
    rng = np.random.default_rng(seed + 10)
    kw = {}
    if robust:  # Student-t weights per view and component, variances growing with range
        kw = {"lam": rng.uniform(0.2, 1.5, (len(blocks), 6)),
              "lrel": np.log(rng.uniform(4.5, 6.0, len(blocks)) / 5.2), "fit_gamma": True}
    f = _reml_objective(blocks, fixed, **kw)
    for _ in range(3):
        theta = np.r_[rng.normal(0.0, 0.3), rng.normal(-1.0, 1.0, 6)]
        if robust:
            theta = np.r_[theta, rng.normal(2.0, 1.5)]
        val, grad = f(theta)
        h = 1e-6
        num = np.array([(f(theta + h * e)[0] - f(theta - h * e)[0]) / (2 * h)
                        for e in np.eye(theta.size)])
        assert val < 1e29
        np.testing.assert_allclose(grad, num, rtol=1e-5, atol=1e-5 * np.abs(num).max())
