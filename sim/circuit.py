"""The ROM ore milling circuit: feeder, mill, sump and hydrocyclone as ODEs.

Eight states, all volumes in m3 (time in hours, flows in m3/h, power in kW)::

    x = [X_mw, X_ms, X_mf, X_mr, X_mb,   # mill: water, solids, fines, rocks, balls
         X_sw, X_ss, X_sf]               # sump: water, solids, fines

Fines are part of the solids (X_mf <= X_ms). The inputs are the feeder's water MIW
(m3/h), ore MFS (t/h) and balls MFB (t/h), the sump water SFW (m3/h) and the cyclone
feed CFF (m3/h). The mill equations are the milling module of Le Roux et al. (2013)
that the paper's section 2.1 prints; the sump and the cyclone are the same paper's.

Two parameter sets ship: :data:`LE_ROUX_2013`, the published fit (its survey point is
a test), and :data:`PAPER_POINT_DERIVED`, constants derived so that the same
equations rest at the paper's operating point (its nomenclature table). The derived
set is a variant: the paper does not publish a full parameter set.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "LE_ROUX_2013",
    "PAPER_POINT_DERIVED",
    "PARAMETER_NAMES",
    "STATE_NAMES",
    "CircuitInputs",
    "CircuitParameters",
    "outputs",
    "rhs",
]

FloatArray = NDArray[np.float64]

SUMP_SUCTION_M3 = 1.0
"""Below this sump volume (m3) the pump's flow falls in proportion (it runs dry at 0);
not in the Le Roux model, whose sump never empties at its operating points."""

STATE_NAMES: tuple[str, ...] = ("X_mw", "X_ms", "X_mf", "X_mr", "X_mb", "X_sw", "X_ss", "X_sf")


@dataclass(frozen=True)
class CircuitInputs:
    """The circuit's inputs held over a sample: MIW, SFW, CFF in m3/h; MFS, MFB in t/h."""

    MIW: float
    MFS: float
    MFB: float
    SFW: float
    CFF: float


@dataclass(frozen=True)
class CircuitParameters:
    """Every constant of the circuit (names as in the Le Roux model; units in comments).

    ``ball_consumption`` chooses the ball-wear law: ``"le_roux"`` divides by the charge
    mass ``D_S (X_mr + X_ms) + D_B X_mb``; ``"volume_fraction"`` uses the ball volume
    fraction ``X_mb / (X_mr + X_ms + X_mb)`` (t/h of steel, then / D_B). The paper's own
    eq. 7 (rock fraction, no ball term) has no ball equilibrium, so neither set uses it.
    ``pse_delay_h`` (the particle-size analyser) and ``mfs_delay_h`` (the feed conveyor)
    are transport delays outside the Le Roux model, whole samples in the plant.
    """

    alpha_f: float  # fraction of fines in the feed ore
    alpha_r: float  # fraction of rocks in the feed ore
    phi_f: float  # kWh per t of fines produced (ore hardness)
    phi_r: float  # kWh per t of rock abraded
    phi_b: float  # kWh per t of steel abraded
    D_S: float  # ore density, t/m3
    D_B: float  # steel density, t/m3
    eps_sv: float  # max solids volume fraction of slurry at zero flow
    V_V: float  # discharge rate per flowing volume, 1/h
    P_max: float  # kW
    delta_Pv: float
    delta_Ps: float
    chi_P: float
    v_Pmax: float  # mill filling at maximum power (fraction)
    phi_Pmax: float  # rheology factor at maximum power
    alpha_speed: float  # fraction of critical speed
    alpha_P: float
    alpha_phif: float
    v_mill: float  # mill volume, m3
    C1: float
    C2: float
    C3: float
    C4: float
    eps_c: float  # coarse-split parameter, m3/h
    alpha_su: float
    Fu_max: float  # max solids fraction of the underflow
    ball_consumption: str = "le_roux"
    pse_delay_h: float = 0.0
    mfs_delay_h: float = 0.0

    def scaled(self, name: str, factor: float) -> CircuitParameters:
        """A copy with parameter ``name`` multiplied by ``factor``."""
        value = float(getattr(self, name)) * factor
        changes: dict[str, Any] = {name: value}
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


PARAMETER_NAMES: tuple[str, ...] = tuple(
    f.name for f in fields(CircuitParameters) if f.name != "ball_consumption"
)
"""Parameters a scenario may change (all numeric ones)."""

LE_ROUX_2013 = CircuitParameters(
    alpha_f=0.055,
    alpha_r=0.465,
    phi_f=29.6,
    phi_r=6.03,
    phi_b=90.0,
    D_S=3.2,
    D_B=7.85,
    eps_sv=0.6,
    V_V=84.0,
    P_max=1662.0,
    delta_Pv=0.5,
    delta_Ps=0.5,
    chi_P=0.0,
    v_Pmax=0.34,
    phi_Pmax=0.57,
    alpha_speed=0.712,
    alpha_P=1.0,
    alpha_phif=0.01,
    v_mill=59.12,
    C1=0.6,
    C2=0.7,
    C3=4.0,
    C4=4.0,
    eps_c=129.0,
    alpha_su=0.87,
    Fu_max=0.6,
)
"""The published fit of Le Roux et al. (2013) (as in its public implementations)."""

PAPER_POINT_DERIVED = CircuitParameters(
    alpha_f=0.1,
    alpha_r=0.1,
    phi_f=28.38,
    phi_r=69.0,
    phi_b=94.0,
    D_S=2.708,
    D_B=7.85,
    eps_sv=0.6,
    V_V=40.24,
    P_max=1986.5,
    delta_Pv=1.0,
    delta_Ps=1.0,
    chi_P=0.0,
    v_Pmax=0.45,
    phi_Pmax=0.51,
    alpha_speed=1.0,
    alpha_P=0.82,
    alpha_phif=0.01,
    v_mill=100.0,
    C1=0.6,
    C2=0.7,
    C3=4.0,
    C4=4.0,
    eps_c=251.9,
    alpha_su=0.1193,
    Fu_max=0.6,
    ball_consumption="volume_fraction",
    pse_delay_h=40.0 / 3600.0,
    mfs_delay_h=190.0 / 3600.0,
)
"""Derived for the paper's operating point (see ``docs/pages/circuit.md``).

From the paper's table: alpha_f, alpha_r, phi_r, phi_b, eps_sv, v_mill, v_Pmax,
phi_Pmax, delta_P*, chi_P, alpha_phif (and no speed term in its eq. 14). Derived by
steady-state balances at the nominal states: D_S (cyclone water/fines split and PSE),
V_V (mill discharge = CFF - SFW), phi_f (PSE 0.80; the table rounds it to 28), P_max
(rock balance; the table gives 2000), eps_c and alpha_su (cyclone split). The delays
make the identified PSE-row dead times those of the paper's eq. 16.
"""


def rhs(x: FloatArray, u: CircuitInputs, p: CircuitParameters) -> FloatArray:
    """dx/dt of the circuit (m3/h) at state ``x`` with inputs ``u`` held.

    Written with scalar ``math`` operations: the plant calls it a few times per
    sample, where numpy's per-call overhead would dominate.
    """
    d, _ = _evaluate(x, u, p)
    return d


def outputs(x: FloatArray, u: CircuitInputs, p: CircuitParameters) -> dict[str, float]:
    """Named algebraic quantities at ``x``: PSE (fraction), LOAD (fraction of the mill
    volume), SLEV (m3), P_mill (kW), phi, CFD (t/m3) and the flows."""
    _, out = _evaluate(x, u, p)
    return out


def _evaluate(
    x: FloatArray, u: CircuitInputs, p: CircuitParameters
) -> tuple[FloatArray, dict[str, float]]:
    Xmw, Xms, Xmf, Xmr, Xmb, Xsw, Xss, Xsf = (float(v) for v in x)
    # Feeder.
    ore = u.MFS / p.D_S
    Vfso, Vffo, Vfro, Vfbo = ore * (1 - p.alpha_r), ore * p.alpha_f, ore * p.alpha_r, u.MFB / p.D_B
    # Mill.
    phi = math.sqrt(min(max(1.0 - (1.0 / p.eps_sv - 1.0) * Xms / Xmw, 0.0), 1.0))
    load = Xmw + Xms + Xmr + Xmb
    Zx = load / (p.v_mill * p.v_Pmax) - 1.0
    Zr = phi / p.phi_Pmax - 1.0
    power = p.P_max * (
        1.0
        - p.delta_Pv * Zx * Zx
        - 2.0 * p.chi_P * p.delta_Pv * p.delta_Ps * Zx * Zr
        - p.delta_Ps * Zr * Zr
    )
    power = min(max(power, 0.0), p.P_max) * p.alpha_speed**p.alpha_P
    RC = power * phi / (p.D_S * p.phi_r) * Xmr / (Xmr + Xms)
    FP = power / (p.D_S * p.phi_f * (1.0 + p.alpha_phif * (load / p.v_mill - p.v_Pmax)))
    if p.ball_consumption == "le_roux":
        BC = power * phi / p.phi_b * Xmb / (p.D_S * (Xmr + Xms) + p.D_B * Xmb)
    else:
        BC = power * phi / p.phi_b * Xmb / (Xmr + Xms + Xmb) / p.D_B
    q = p.V_V * phi * Xmw / (Xmw + Xms)
    Vmwo, Vmso, Vmfo = q * Xmw, q * Xms, q * Xmf
    # Sump: the pump draws the mixed contents, and loses suction as the sump empties.
    svol = Xsw + Xss
    cff = u.CFF * min(svol / SUMP_SUCTION_M3, 1.0)
    Vswo, Vsso, Vsfo = cff * Xsw / svol, cff * Xss / svol, cff * Xsf / svol
    # Hydrocyclone.
    Vcci = Vsso - Vsfo
    Fi = Vsso / cff
    Pi = Vsfo / Vsso
    Vccu = (
        Vcci
        * (1.0 - p.C1 * math.exp(-cff / p.eps_c))
        * (1.0 - (Fi / p.C2) ** p.C3)
        * (1.0 - Pi**p.C4)
    )
    Fu = p.Fu_max - (p.Fu_max - Fi) * math.exp(-Vccu / (p.alpha_su * p.eps_c))
    split = (Vccu - Fu * Vccu) / (Fu * Vswo + Fu * Vsfo - Vsfo)
    Vcwu, Vcfu = Vswo * split, Vsfo * split
    Vcfo, Vcco = Vsfo - Vcfu, Vcci - Vccu
    d = np.array(
        [
            u.MIW + Vcwu - Vmwo,
            Vfso + Vccu + Vcfu - Vmso + RC,
            Vffo + Vcfu - Vmfo + FP,
            Vfro - RC,
            Vfbo - BC,
            Vmwo - Vswo + u.SFW,
            Vmso - Vsso,
            Vmfo - Vsfo,
        ]
    )
    out = {
        "PSE": Vcfo / (Vcco + Vcfo),
        "LOAD": load / p.v_mill,
        "SLEV": svol,
        "P_mill": power,
        "phi": phi,
        "CFD": (Xsw + p.D_S * Xss) / svol,
        "RC": RC,
        "FP": FP,
        "BC": BC,
        "V_mwo": Vmwo,
        "V_mso": Vmso,
        "V_cwu": Vcwu,
        "V_csu": Vccu + Vcfu,
    }
    return d, out
