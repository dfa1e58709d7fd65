"""GliderParams: the paper's Tables 1-3 as defaults, and validation that names the bad field."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim import kernel
from sim.params import PARAM_ORDER, GliderParams, added_mass_matrix, total_mass_matrix


def test_defaults_are_the_papers_tables() -> None:
    p = GliderParams()
    # Table 1
    assert (p.x_alpha0, p.x_alpha2, p.y_beta1, p.y_p1, p.y_r1) == (-0.05869, 3.971, -0.8390, -0.01076, 0.3052)
    assert (p.z_alpha0, p.z_alpha1, p.z_q1, p.k_p1) == (0.001184, -5.630, -0.7545, -0.1359)
    assert (p.m_alpha1, p.m_q1, p.n_p1, p.n_r1, p.n_beta1) == (-0.4273, -0.1168, 0.006628, -0.1658, 0.02747)
    # Table 2
    assert (p.length_m, p.mass_kg, p.wing_area_m2, p.rho_kg_m3) == (1.6730, 49.1930, 0.15, 998.2)
    assert (p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2) == (0.8265, 7.5484, 8.0888)
    # Table 3
    assert (p.lambda11_kg, p.lambda22_kg, p.lambda26_kg_m, p.lambda33_kg) == (2.13, 44.77, -1.73, 63.13)
    assert (p.lambda35_kg_m, p.lambda44_kg_m2, p.lambda55_kg_m2, p.lambda66_kg_m2) == (4.75, 1.54, 6.38, 6.46)
    # Secs. 5-6 and 2.3
    assert (p.g_m_s2, p.x_g_m, p.z_g_m, p.buoyancy_n) == (9.81, 0.0013, 0.005, 4.9)
    assert GliderParams.paper_linearization().x_g_m == 0.0023


def test_frozen_hashable_and_replace_rebuilds_the_packed_vector() -> None:
    p = GliderParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass_kg = 1.0  # type: ignore[misc]
    q = dataclasses.replace(p, x_g_m=0.002)
    assert q.vector[PARAM_ORDER.index("x_g_m")] == 0.002
    assert p == GliderParams() and hash(p) == hash(GliderParams()) and p != q
    assert not p.vector.flags.writeable


def test_packed_vector_matches_the_kernel_indices() -> None:
    p = GliderParams()
    for name, idx in (("x_alpha0", kernel.XA0), ("n_beta1", kernel.NB1), ("length_m", kernel.LEN),
                      ("mass_kg", kernel.MASS), ("izz_kg_m2", kernel.IZZ), ("lambda11_kg", kernel.L11),
                      ("lambda26_kg_m", kernel.L26), ("lambda35_kg_m", kernel.L35),
                      ("lambda66_kg_m2", kernel.L66), ("g_m_s2", kernel.GRAV), ("x_g_m", kernel.XG),
                      ("z_g_m", kernel.ZG)):
        assert PARAM_ORDER[idx] == name
    assert [p.vector[i] for i in range(len(PARAM_ORDER))] == [getattr(p, n) for n in PARAM_ORDER]


def test_added_mass_cross_terms_are_symmetric() -> None:
    m = added_mass_matrix(GliderParams())
    assert np.array_equal(m, m.T)
    assert m[1, 5] == -1.73 and m[2, 4] == 4.75
    assert np.count_nonzero(m - np.diag(np.diag(m))) == 4


@pytest.mark.parametrize(
    ("field", "value"),
    [("mass_kg", 0.0), ("mass_kg", -1.0), ("length_m", 0.0), ("rho_kg_m3", -998.2), ("ixx_kg_m2", 0.0),
     ("wing_area_m2", -0.1), ("g_m_s2", 0.0), ("lambda22_kg", -1.0), ("lambda66_kg_m2", -0.1),
     ("mass_kg", math.nan), ("x_alpha0", math.inf), ("x_g_m", -math.inf), ("n_beta1", math.nan)],
)
def test_impossible_values_raise_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        GliderParams(**{field: value})


def test_non_number_raises_naming_the_field() -> None:
    with pytest.raises(ValueError, match="z_g_m"):
        GliderParams(z_g_m="0.005")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mass_kg"):
        GliderParams(mass_kg=True)  # type: ignore[arg-type]


def test_mass_matrix_not_positive_definite_raises_naming_the_coupling() -> None:
    # (m + λ22)(Izz + λ66) = 93.96 × 14.55 ≈ 1367: a λ26 of 40 kg·m makes the (v, r) block indefinite.
    with pytest.raises(ValueError, match="lambda26_kg_m"):
        GliderParams(lambda26_kg_m=40.0)
    with pytest.raises(ValueError, match="lambda35_kg_m"):
        GliderParams(lambda35_kg_m=-40.0)
    # A CG offset so large that m R̂_G dominates the inertias: the whole matrix is indefinite.
    with pytest.raises(ValueError, match="x_g_m"):
        GliderParams(x_g_m=1.0)


def test_default_mass_matrix_is_positive_definite_over_the_y_g_range() -> None:
    for y_g in np.linspace(-0.005, 0.005, 5):
        mat = total_mass_matrix(GliderParams(), float(y_g))
        assert np.allclose(mat, mat.T)
        assert np.linalg.eigvalsh(mat).min() > 0.5
