"""``glider linearize``: the y_G -> ψ model of Sec. 2.3 (Eqs. 21-23) at the paper's state or at our trim."""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

HELP = "linearize the six-DOF model to the y_G -> yaw transfer function F(s), its ZOH F(z) and ARX (Eq. 23)"

STATE_NAMES = ("x", "y", "z", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--at", choices=("paper", "trim"), default="paper",
                        help="operating point: the state listed in Sec. 2.3 (paper) or the model's own steady "
                             "glide (trim); default paper")
    parser.add_argument("--x-g", type=float, default=0.0023, metavar="M",
                        help="x_G, longitudinal CG offset in m (default 0.0023, the Sec. 2.3 value; "
                             "Secs. 5-6 use 0.0013)")
    parser.add_argument("--buoyancy", type=float, default=4.9, metavar="N",
                        help="net buoyancy B in N, positive downward (default 4.9)")
    parser.add_argument("--dt", type=float, default=0.1, metavar="S", help="sample time Ts in s (default 0.1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the last line of stdout)")


def _num(x: complex | float) -> float | list[float]:
    """A real number as a float; a complex one as [re, im]."""
    z = complex(x)
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return float(z.real)
    return [float(z.real), float(z.imag)]


def _floats(arr: Any) -> list[float]:
    return [float(v) for v in arr]


def result_dict(lin: Any, params: Any, at: str) -> dict[str, Any]:
    """The JSON object of ``glider linearize --json``."""
    import numpy as np

    from sim.linearize import paper_tf_s, zoh_arx

    eq: dict[str, Any] = {n: float(v) for n, v in zip(STATE_NAMES, lin.state, strict=True)}
    eq.update(at=at, x_g_m=params.x_g_m, y_g_m=lin.y_g_m, z_g_m=params.z_g_m, buoyancy_n=lin.buoyancy_n,
              residual_max=float(max(abs(v) for v in lin.residual[3:])))
    pnum, pden = paper_tf_s()
    pa, pb = zoh_arx(pnum, pden, lin.dt_s)
    return {
        "equilibrium": eq,
        "order": lin.order,
        "tf_s": {"num": _floats(lin.tf_s.num), "den": _floats(lin.tf_s.den)},
        "poles_s": [_num(p) for p in lin.poles_s],
        "zeros_s": [_num(z) for z in lin.zeros_s],
        "gain_s": lin.gain_s,
        "rate_gain_rad_s_per_m": lin.rate_gain_rad_s_per_m,
        "tf_z": {"num": _floats(lin.tf_z.num), "den": _floats(lin.tf_z.den)},
        "arx": {"a": _floats(lin.arx_a), "b": _floats(lin.arx_b)},
        "dt_s": lin.dt_s,
        "paper": {
            "tf_s": {"num": _floats(pnum), "den": _floats(pden)},
            "poles_s": [_num(p) for p in np.sort_complex(np.roots(pden))],
            "zeros_s": [_num(z) for z in np.sort_complex(np.roots(pnum))],
            "arx_exact_zoh": {"a": _floats(pa), "b": _floats(pb)},
        },
    }


def _poly(coeffs: list[float], var: str) -> str:
    n = len(coeffs) - 1
    terms = []
    for i, c in enumerate(coeffs):
        if c == 0.0:
            continue
        k = n - i
        power = "" if k == 0 else (var if k == 1 else f"{var}^{k}")
        terms.append(f"{c:+.5g}{'·' + power if power else ''}")
    return " ".join(terms) if terms else "0"


def _summary(d: dict[str, Any]) -> str:
    eq = d["equilibrium"]
    fmt = ", ".join
    lines = [
        f"operating point ({eq['at']}): u={eq['u']:.5g} m/s, w={eq['w']:.5g} m/s, theta={eq['theta']:.5g} rad, "
        f"x_G={eq['x_g_m']:.5g} m, B={eq['buoyancy_n']:.5g} N (max |d(nu, angles)/dt| = {eq['residual_max']:.3g})",
        f"minimal order {d['order']}",
        f"F(s) = ({_poly(d['tf_s']['num'], 's')}) / ({_poly(d['tf_s']['den'], 's')})",
        f"  poles: {fmt(str(p) if isinstance(p, list) else f'{p:.5g}' for p in d['poles_s'])}",
        f"  zeros: {fmt(str(z) if isinstance(z, list) else f'{z:.5g}' for z in d['zeros_s'])}",
        f"  gain k = {d['gain_s']:.5g}, steady yaw rate per y_G = {d['rate_gain_rad_s_per_m']:.5g} rad/s/m",
        f"F(z), ZOH at Ts={d['dt_s']} s = ({_poly(d['tf_z']['num'], 'z')}) / ({_poly(d['tf_z']['den'], 'z')})",
        f"ARX (Eq. 23): a = [{fmt(f'{a:.6g}' for a in d['arx']['a'])}]",
        f"              b = [{fmt(f'{b:.6g}' for b in d['arx']['b'])}]",
        f"paper F(s) = ({_poly(d['paper']['tf_s']['num'], 's')}) / ({_poly(d['paper']['tf_s']['den'], 's')})",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from sim.linearize import PAPER_EQUILIBRIUM, linearize, trim
    from sim.params import GliderParams

    for name in ("x_g", "buoyancy", "dt"):
        if not math.isfinite(getattr(args, name)):
            print(f"error: --{name.replace('_', '-')} must be finite", file=sys.stderr)
            return 2
    if args.dt <= 0.0:
        print("error: --dt must be > 0", file=sys.stderr)
        return 2
    try:
        params = GliderParams(x_g_m=args.x_g)
        state = PAPER_EQUILIBRIUM if args.at == "paper" else trim(params, args.buoyancy)
        lin = linearize(params, state, args.buoyancy, 0.0, args.dt)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    d = result_dict(lin, params, args.at)
    print(json.dumps(d) if args.json else _summary(d))
    return 0
