"""TP-GMM against pbdlib-matlab (Octave) and pbdlib-python reference outputs.

The references and their conventions are described in tests/data/CONFORMANCE.md (a copy
of ../shared/conformance/tpgmm/README.md). Files found in ../shared are used whole; the
slice in tests/data keeps a user's clone checking conformance.
"""

from __future__ import annotations

import numpy as np
import pytest

from learner.tpgmm import TPGMM

from .conftest import DATA, load_case

METHODS = ("gmr_then_product", "product_then_gmr")
OCTAVE = [f"octave_data02_K{k}" for k in (3, 4, 5, 6)]
PBDLIB = [f"reach_target_N{n}_K{k}" for n in (4, 8) for k in (3, 4, 5, 6)]


def rel_err(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(a - ref)) / np.max(np.abs(ref)))


def test_slice_is_present() -> None:
    # The bundled slice must stay in the repository, so that a clone without ../shared
    # still runs conformance.
    for name in ("octave_data02_K4", "reach_target_N8_K5", "reach_target_N4_K6"):
        assert (DATA / f"{name}.npz").exists()


@pytest.mark.parametrize("name", OCTAVE)
def test_fit_matches_octave(name: str) -> None:
    d = load_case(name)
    K = d["priors"].shape[0]
    model = TPGMM(K, reg=float(d["reg"]), init="time_bins").fit(d["demos"], d["frames"])
    assert model.n_iter_ == int(d["n_iter"])
    assert rel_err(model.priors_, d["priors"]) < 1e-6
    assert rel_err(model.means_, d["mu"]) < 1e-6
    assert rel_err(model.covariances_, d["sigma"]) < 1e-6
    for method in METHODS:
        mean, cov = model.reproduce_batch(d["t"], d["repro_A"], d["repro_b"], method=method)
        assert rel_err(mean, d[f"{method}_mu"]) < 1e-6, method
        assert rel_err(cov, d[f"{method}_sigma"]) < 1e-6, method


@pytest.mark.parametrize("name", OCTAVE + PBDLIB)
def test_reproduction_from_stored_parameters(name: str) -> None:
    d = load_case(name)
    model = TPGMM.from_parameters(d["priors"], d["mu"], d["sigma"], reg=float(d["reg"]))
    for method in METHODS:
        mean, cov = model.reproduce_batch(d["t"], d["repro_A"], d["repro_b"], method=method)
        assert rel_err(mean, d[f"{method}_mu"]) < 1e-10, method
        assert rel_err(cov, d[f"{method}_sigma"]) < 1e-10, method


@pytest.mark.parametrize("name", PBDLIB)
def test_fit_close_to_pbdlib_python(name: str) -> None:
    # pbdlib-python initialises per demo (init_hmm_kbins) and tests its minimum step
    # count one step later, so with the MATLAB conventions the means differ by about
    # 2e-4 to 3e-3, up to 3e-2 at N4/K6 where pbdlib hit its step limit (reference README).
    d = load_case(name)
    K = d["priors"].shape[0]
    model = TPGMM(K, reg=float(d["reg"])).fit(d["demos"], d["frames"])
    tol = 3e-2 if name == "reach_target_N4_K6" else 3e-3
    assert np.max(np.abs(model.means_ - d["mu"])) < tol
    # Priors and covariances move by the same few steps' worth: ~1e-5 relative here,
    # 1e-3 at N4/K6.
    loose = 2e-3 if name == "reach_target_N4_K6" else 1e-4
    assert np.max(np.abs(model.priors_ - d["priors"])) < loose
    assert rel_err(model.covariances_, d["sigma"]) < loose
