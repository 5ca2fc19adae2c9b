"""Parity with every value of ../shared/data/optical/reference_metrics.csv."""

from __future__ import annotations

import warnings
from functools import cache
from pathlib import Path

import pytest

from sonoptic.metrics import UCIQEResult, UIQMResult, uciqe, uiqm
from tests.metrics._data import IMAGES, load_rgb, reference

UIQM_COLUMNS = {"funie": "funie", "xueleichen": "xuelei", "matlab": "matlab_bility"}
UCIQE_COLUMNS = {
    "xueleichen": "uciqe_xuelei",
    "tong": "uciqe_tong",
    "jou": "uciqe_jou",
    "matlab": "uciqe_matlab_bility_emulcform",
}


@cache
def _uiqm(data: Path, name: str, convention: str) -> UIQMResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return uiqm(load_rgb(data, name), convention=convention)


@cache
def _uciqe(data: Path, name: str, convention: str) -> UCIQEResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return uciqe(load_rgb(data, name), convention=convention)


def _close(value: float, ref: float, *, rel: float = 1e-5, abs_near_zero: float = 1e-6) -> bool:
    return abs(value - ref) <= max(rel * abs(ref), abs_near_zero)


@pytest.mark.parametrize("name", IMAGES)
@pytest.mark.parametrize("component", ["uiqm", "uicm", "uism", "uiconm"])
@pytest.mark.parametrize("convention", sorted(UIQM_COLUMNS))
def test_uiqm_matches_reference(shared_data: Path, name: str, component: str,
                                convention: str) -> None:
    ref = reference(shared_data)[name][f"{component}_{UIQM_COLUMNS[convention]}"]
    res = _uiqm(shared_data, name, convention)
    assert res.convention == convention
    value = getattr(res, component)
    assert _close(value, ref), f"{name} {convention} {component}: {value!r} != {ref!r}"


@pytest.mark.parametrize("name", IMAGES)
@pytest.mark.parametrize("convention", sorted(UCIQE_COLUMNS))
def test_uciqe_matches_reference(shared_data: Path, name: str, convention: str) -> None:
    ref = reference(shared_data)[name][UCIQE_COLUMNS[convention]]
    res = _uciqe(shared_data, name, convention)
    assert res.convention == convention
    if convention == "matlab":
        # the reference itself emulates MATLAB's applycform/stretchlim in Octave
        assert abs(res.uciqe - ref) <= 5e-3, f"{name}: {res.uciqe!r} vs {ref!r}"
    else:
        assert _close(res.uciqe, ref), f"{name}: {res.uciqe!r} != {ref!r}"


@pytest.mark.parametrize("name", [n for n in IMAGES if n.startswith("euvp_")])
def test_funie_256_column_equals_native_for_256_images(shared_data: Path, name: str) -> None:
    # uiqm_funie_256 is FUnIE's measure_uiqm.py resize + the metric; the resize is not part
    # of the metric, and for 256x256 inputs it is the identity.
    row = reference(shared_data)[name]
    assert (row["width"], row["height"]) == (256, 256)
    assert _close(_uiqm(shared_data, name, "funie").uiqm, row["uiqm_funie_256"])


def test_components_combine_to_total(shared_data: Path) -> None:
    for conv in ("sonoptic", *UIQM_COLUMNS):
        r = _uiqm(shared_data, "lsui_94.jpg", conv)
        assert r.uiqm == pytest.approx(0.0282 * r.uicm + 0.2953 * r.uism + 3.5753 * r.uiconm,
                                       rel=1e-12)
    for conv in ("sonoptic", *UCIQE_COLUMNS):
        c = _uciqe(shared_data, "lsui_94.jpg", conv)
        assert c.uciqe == pytest.approx(0.4680 * c.sigma_c + 0.2745 * c.con_l + 0.2576 * c.mu_s,
                                        rel=1e-12)


