"""Physical and hydrodynamic parameters of the glider (Tables 1-3 of the paper, plus R_G and B).

All fields are SI with the unit in the name; the dimensionless Taylor coefficients of Table 1 carry no suffix.
The defaults are the paper's values for the experiments of Secs. 5-6 (x_G = 0.0013 m); the linearization of
Sec. 2.3 uses x_G = 0.0023 m, see :meth:`GliderParams.paper_linearization`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Layout of the packed parameter vector handed to the compiled kernel (sim/kernel.py). One place defines it.
PARAM_ORDER: tuple[str, ...] = (
    "x_alpha0", "x_alpha2", "y_beta1", "y_p1", "y_r1", "z_alpha0", "z_alpha1", "z_q1",
    "k_p1", "m_alpha1", "m_q1", "n_p1", "n_r1", "n_beta1",
    "length_m", "mass_kg", "wing_area_m2", "rho_kg_m3", "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2",
    "lambda11_kg", "lambda22_kg", "lambda26_kg_m", "lambda33_kg", "lambda35_kg_m",
    "lambda44_kg_m2", "lambda55_kg_m2", "lambda66_kg_m2",
    "g_m_s2", "x_g_m", "z_g_m",
)

_POSITIVE = (
    "length_m", "mass_kg", "wing_area_m2", "rho_kg_m3", "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2", "g_m_s2",
)
_NON_NEGATIVE = (
    "lambda11_kg", "lambda22_kg", "lambda33_kg", "lambda44_kg_m2", "lambda55_kg_m2", "lambda66_kg_m2",
)


@dataclass(frozen=True, slots=True)
class GliderParams:
    """Parameters of the six-DOF model, Eqs. (6)-(18).

    Table 1 (viscous coefficients, dimensionless): ``x_alpha0`` = X_α^0, ``x_alpha2`` = X_α^2,
    ``y_beta1`` = Y_β^1, ``y_p1`` = Y_P^1, ``y_r1`` = Y_R^1, ``z_alpha0`` = Z_α^0, ``z_alpha1`` = Z_α^1,
    ``z_q1`` = Z_Q^1, ``k_p1`` = K_P^1, ``m_alpha1`` = M_α^1, ``m_q1`` = M_Q^1 (printed "Y_Q^1" in Eq. 14),
    ``n_p1`` = N_P^1, ``n_r1`` = N_R^1, ``n_beta1`` = N_β^1.

    Table 2: ``length_m`` L, ``mass_kg`` m, ``wing_area_m2`` S, ``rho_kg_m3`` ρ, ``ixx_kg_m2``,
    ``iyy_kg_m2``, ``izz_kg_m2`` (the diagonal of M_B, constant, Sec. 2.2.1).

    Table 3 (added mass, Eq. 18): ``lambda11_kg`` ... ``lambda66_kg_m2``; the cross terms ``lambda26_kg_m``
    and ``lambda35_kg_m`` sit symmetrically at (2,6)/(6,2) and (3,5)/(5,3).

    ``g_m_s2`` gravity; ``x_g_m``, ``z_g_m`` the fixed components of R_G (m, body frame; y_G is the control
    input); ``buoyancy_n`` the nominal net buoyancy B (N, positive = net downward force, the glider dives).
    The dynamics take B as an input; this field is only the default the scenarios and the CLI start from.

    Raises
    ------
    ValueError
        If a field is not finite, a physical size is not positive, an added mass is negative, or the
        generalized mass matrix of Eqs. (6)+(18) is not positive definite. The message names the field.
    """

    # Table 1
    x_alpha0: float = -0.05869
    x_alpha2: float = 3.971
    y_beta1: float = -0.8390
    y_p1: float = -0.01076
    y_r1: float = 0.3052
    z_alpha0: float = 0.001184
    z_alpha1: float = -5.630
    z_q1: float = -0.7545
    k_p1: float = -0.1359
    m_alpha1: float = -0.4273
    m_q1: float = -0.1168
    n_p1: float = 0.006628
    n_r1: float = -0.1658
    n_beta1: float = 0.02747
    # Table 2
    length_m: float = 1.6730
    mass_kg: float = 49.1930
    wing_area_m2: float = 0.15
    rho_kg_m3: float = 998.2
    ixx_kg_m2: float = 0.8265
    iyy_kg_m2: float = 7.5484
    izz_kg_m2: float = 8.0888
    # Table 3
    lambda11_kg: float = 2.13
    lambda22_kg: float = 44.77
    lambda26_kg_m: float = -1.73
    lambda33_kg: float = 63.13
    lambda35_kg_m: float = 4.75
    lambda44_kg_m2: float = 1.54
    lambda55_kg_m2: float = 6.38
    lambda66_kg_m2: float = 6.46
    # Sec. 2.1, Secs. 5-6
    g_m_s2: float = 9.81
    x_g_m: float = 0.0013
    z_g_m: float = 0.005
    buoyancy_n: float = 4.9
    # Packed copy for the compiled kernel, built once here (not part of equality or repr).
    vector: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "vector":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"GliderParams.{f.name} must be a real number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"GliderParams.{f.name} must be finite, got {value!r}")
        for name in _POSITIVE:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"GliderParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0.0:
                raise ValueError(f"GliderParams.{name} must be >= 0, got {getattr(self, name)!r}")
        vec = np.array([float(getattr(self, n)) for n in PARAM_ORDER], dtype=np.float64)
        vec.setflags(write=False)
        object.__setattr__(self, "vector", vec)
        self._check_mass_matrix()

    def _check_mass_matrix(self) -> None:
        """Raise ValueError naming the field(s) if M_RB + M_add (Eqs. 6, 18) is not positive definite."""
        m = self.mass_kg
        # The lateral (v, r) and vertical (w, q) couplings of Table 3 are the only off-diagonal added masses.
        pairs = (
            ("lambda26_kg_m", m + self.lambda22_kg, self.izz_kg_m2 + self.lambda66_kg_m2, self.lambda26_kg_m),
            ("lambda35_kg_m", m + self.lambda33_kg, self.iyy_kg_m2 + self.lambda55_kg_m2, self.lambda35_kg_m),
        )
        for name, a, d, c in pairs:
            if a * d - c * c <= 0.0:
                raise ValueError(
                    f"GliderParams.{name}={c!r} makes the mass matrix (Eqs. 6, 18) not positive definite"
                )
        for y_g in (0.0, 0.005, -0.005):  # the matrix depends on y_G; check it over the moving-mass range
            if np.linalg.eigvalsh(total_mass_matrix(self, y_g)).min() <= 0.0:
                raise ValueError(
                    f"GliderParams.x_g_m={self.x_g_m!r}/z_g_m={self.z_g_m!r} make the mass matrix (Eqs. 6, 18)"
                    f" not positive definite at y_G={y_g} m"
                )

    @classmethod
    def paper_linearization(cls) -> GliderParams:
        """The variant of Sec. 2.3: R_G = [0.0023, 0, 0.005] m, B = 4.9 N."""
        return cls(x_g_m=0.0023)


def skew(vec: FloatArray) -> FloatArray:
    """The cross-product matrix '^' of Sec. 2.1: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = vec
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def added_mass_matrix(params: GliderParams) -> FloatArray:
    """M_add of Eq. (18) from Table 3 (6x6, symmetric; units kg, kg·m, kg·m²)."""
    p = params
    mat = np.diag(
        [p.lambda11_kg, p.lambda22_kg, p.lambda33_kg, p.lambda44_kg_m2, p.lambda55_kg_m2, p.lambda66_kg_m2]
    )
    mat[1, 5] = mat[5, 1] = p.lambda26_kg_m
    mat[2, 4] = mat[4, 2] = p.lambda35_kg_m
    return mat


def rigid_body_mass_matrix(params: GliderParams, y_g_m: float) -> FloatArray:
    """The left-hand matrix of Eq. (6): [[m I3, -m R̂_G], [m R̂_G, M_B]], with R_G = [x_G, y_G, z_G]."""
    m = params.mass_kg
    r_hat = skew(np.array([params.x_g_m, y_g_m, params.z_g_m]))
    mat = np.zeros((6, 6))
    mat[:3, :3] = m * np.eye(3)
    mat[:3, 3:] = -m * r_hat
    mat[3:, :3] = m * r_hat
    mat[3:, 3:] = np.diag([params.ixx_kg_m2, params.iyy_kg_m2, params.izz_kg_m2])
    return mat


def total_mass_matrix(params: GliderParams, y_g_m: float) -> FloatArray:
    """M_RB(y_G) + M_add: Eq. (18) moved to the left-hand side of Eq. (6). Affine in y_G."""
    return rigid_body_mass_matrix(params, y_g_m) + added_mass_matrix(params)
