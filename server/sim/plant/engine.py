"""Crank-angle cylinder torque of a four-stroke diesel (seeds/001 §3.2), as compiled functions.

Crank angle of cylinder i: phi_i = (theta - theta_i) mod 4 pi (rad; 720 deg), phi = 0 at the gas-exchange
TDC, 2 pi at firing TDC. Strokes: intake [0, pi), compression [pi, 2 pi), expansion [2 pi, 3 pi),
exhaust [3 pi, 4 pi).

- Basic torque (zero mean): the gauge gas pressure (p - p_amb) with p = p1 in intake and exhaust and
  p = p1 (V1 / V)^n in compression and expansion, through the crank slider, plus the oscillating masses
  (-m_osc * s''(phi) * s'(phi) * omega^2).
- Effective torque (expansion only): a * phi*^2 * exp(-b phi*), phi* = phi - 2 pi, b = 2 / phi*_max,
  a = 4 * 4 pi * M_ind / phi*_max^3, so its mean over the cycle is M_ind (to exp(-12) * 85 ~ 5e-4).
- M_ind = eta_i * q * H_u / (4 pi) per cylinder from the quantity q latched at its firing TDC.
- Friction: the drag curve's torque shared equally by the cylinders.

How the step sees the torque. With compensation the kernel applies, over a step that turns the
crank through [phi0, phi0 + dphi], the step-mean torque W / dphi, where W is the exact work of the
piecewise torque: every piece has a closed-form integral (p dV for the polytropic and the constant
pressure, the oscillating torque is -d/dphi(m omega^2 s'^2 / 2), the effective torque has an
elementary antiderivative), with breakpoints at the stroke boundaries and the firing TDC located inside
the step. The quantity latch at firing TDC happens at its exact angle. So the crank torque is right
whatever the step, and the mean over a cycle is the map's value exactly, not to O(step).
Conventional handling samples the torque at the grid angle (stroke decided there) and holds it
for the step, and latches the quantity at the grid point after the firing TDC.
Why work per step: it is exact for any step size at constant speed, costs one closed form per
cylinder and step, and it is the same physics the reference integrates pointwise (`cylinder_torque_nm`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.sim.trucks.params import AMBIENT_PRESSURE_BAR, Engine

FOUR_PI = 4.0 * math.pi
TWO_PI = 2.0 * math.pi
PA_PER_BAR = 1.0e5

# Indices into the engine parameter vector (see engine_params).
EP_CRANK_RADIUS_M = 0
EP_CONROD_M = 1
EP_PISTON_AREA_M2 = 2
EP_CLEARANCE_VOLUME_M3 = 3
EP_BDC_VOLUME_M3 = 4
EP_POLYTROPIC_EXPONENT = 5
EP_OSCILLATING_MASS_KG = 6
EP_EFFECTIVE_B_PER_RAD = 7
EP_EFFECTIVE_A_PER_NM = 8
EP_INDICATED_NM_PER_MG = 9
EP_AMBIENT_PRESSURE_PA = 10
EP_INERTIA_KG_M2 = 11
EP_CYLINDERS = 12
EP_BDC_VOLUME_POW_N = 13  # V1^n, the polytropic constant per unit pressure
# constants the kernels would otherwise recompute at every call
EP_ROD_RATIO = 14  # lambda = r / l
EP_POLYTROPIC_POWER = 15  # 1 - n, the power of V in the polytropic work
EP_POLYTROPIC_WORK_M3 = 16  # V1^n / (1 - n): polytropic work = p1 * this * (V_b^(1-n) - V_a^(1-n))
EP_INV_INERTIA = 17  # 1 / J_e
EP_SIZE = 18


def engine_params(engine: Engine) -> np.ndarray:
    """The engine's scalars as one float64 vector for the kernels (indices EP_*)."""
    p = np.zeros(EP_SIZE)
    radius = engine.stroke_m / 2.0
    area = math.pi / 4.0 * engine.bore_m**2
    clearance = area * engine.stroke_m / (engine.compression_ratio - 1.0)
    phi_max = math.radians(engine.phi_max_deg)
    p[EP_CRANK_RADIUS_M] = radius
    p[EP_CONROD_M] = engine.conrod_m
    p[EP_PISTON_AREA_M2] = area
    p[EP_CLEARANCE_VOLUME_M3] = clearance
    p[EP_BDC_VOLUME_M3] = clearance + area * engine.stroke_m
    p[EP_POLYTROPIC_EXPONENT] = engine.polytropic_exponent
    p[EP_OSCILLATING_MASS_KG] = engine.oscillating_mass_kg
    p[EP_EFFECTIVE_B_PER_RAD] = 2.0 / phi_max
    p[EP_EFFECTIVE_A_PER_NM] = 4.0 * FOUR_PI / phi_max**3
    heating_j_per_mg = 1e-6 * engine.fuel_lower_heating_value_j_kg
    p[EP_INDICATED_NM_PER_MG] = engine.indicated_efficiency * heating_j_per_mg / FOUR_PI
    p[EP_AMBIENT_PRESSURE_PA] = AMBIENT_PRESSURE_BAR * PA_PER_BAR
    p[EP_INERTIA_KG_M2] = engine.inertia_kg_m2
    p[EP_CYLINDERS] = engine.cylinders
    p[EP_BDC_VOLUME_POW_N] = p[EP_BDC_VOLUME_M3] ** engine.polytropic_exponent
    p[EP_ROD_RATIO] = radius / engine.conrod_m
    p[EP_POLYTROPIC_POWER] = 1.0 - engine.polytropic_exponent
    p[EP_POLYTROPIC_WORK_M3] = p[EP_BDC_VOLUME_POW_N] / p[EP_POLYTROPIC_POWER]
    p[EP_INV_INERTIA] = 1.0 / engine.inertia_kg_m2
    return p


def cylinder_offsets_rad(engine: Engine) -> np.ndarray:
    """theta_i of each cylinder (index = cylinder number - 1): its gas-exchange TDC on the 720 deg cycle."""
    offsets = np.zeros(engine.cylinders)
    interval = FOUR_PI / engine.cylinders
    for slot, cylinder in enumerate(engine.firing_order):
        # cylinder fires (phi = 2 pi) at theta = 2 pi + slot * interval
        offsets[cylinder - 1] = (slot * interval) % FOUR_PI
    return offsets


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def interp1(x: float, xs: np.ndarray, ys: np.ndarray) -> float:
    """Piecewise-linear table lookup, held constant beyond the ends."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    w = (x - xs[lo]) / (xs[hi] - xs[lo])
    return ys[lo] + w * (ys[hi] - ys[lo])


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _grid_index(x: float, x0: float, dx: float, n: int) -> tuple[int, float]:
    f = (x - x0) / dx
    if f <= 0.0:
        return 0, 0.0
    if f >= n - 1:
        return n - 2, 1.0
    i = int(f)
    return i, f - i


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def grid_lookup(x: float, y: float, grid: np.ndarray, axes: np.ndarray) -> float:
    """Bilinear lookup on a uniform grid, held at the edges; axes = (x0, x_step, y0, y_step)."""
    i, wi = _grid_index(x, axes[0], axes[1], grid.shape[0])
    j, wj = _grid_index(y, axes[2], axes[3], grid.shape[1])
    low = grid[i, j] + wj * (grid[i, j + 1] - grid[i, j])
    high = grid[i + 1, j] + wj * (grid[i + 1, j + 1] - grid[i + 1, j])
    return low + wi * (high - low)


def resample_scattered(
    x: np.ndarray, y: np.ndarray, values: np.ndarray, points: int
) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, value) data on a uniform points x points grid over their bounding box, for grid_lookup.

    Data that already fill a rectangular grid (VECTO loss maps) are interpolated bilinearly on it;
    scattered data (fuel maps) linearly inside their convex hull and from the nearest point outside.
    Returns (grid, axes) with axes = (x0, x_step, y0, y_step)."""
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator, RegularGridInterpolator

    gx = np.linspace(x.min(), x.max(), points)
    gy = np.linspace(y.min(), y.max(), points)
    mesh_x, mesh_y = np.meshgrid(gx, gy, indexing="ij")
    axes = np.array([gx[0], gx[1] - gx[0], gy[0], gy[1] - gy[0]])
    ux, ix = np.unique(x, return_inverse=True)
    uy, iy = np.unique(y, return_inverse=True)
    filled = np.full((ux.size, uy.size), np.nan)
    filled[ix, iy] = values
    if ux.size * uy.size == x.size and ux.size > 1 and uy.size > 1 and np.all(np.isfinite(filled)):
        interpolate = RegularGridInterpolator((ux, uy), filled)
        return interpolate(np.column_stack([mesh_x.ravel(), mesh_y.ravel()])).reshape(points, points), axes
    xy = np.column_stack([x, y])
    linear = LinearNDInterpolator(xy, values)(mesh_x, mesh_y)
    nearest = NearestNDInterpolator(xy, values)(mesh_x, mesh_y)
    return np.where(np.isfinite(linear), linear, nearest), axes


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def piston_travel_from_trig(sin_phi: float, cos_phi: float, radius: float, conrod: float, lam: float
                            ) -> float:
    """s = r(1 - cos phi) + l(1 - sqrt(1 - lambda^2 sin^2 phi)), from TDC, given sin and cos of phi and
    lambda = r / l."""
    return radius * (1.0 - cos_phi) + conrod * (1.0 - math.sqrt(1.0 - lam * lam * sin_phi * sin_phi))


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def piston_lever_from_trig(sin_phi: float, cos_phi: float, radius: float, lam: float) -> float:
    """ds/dphi = r(sin phi + (lambda/2) sin 2 phi / sqrt(1 - lambda^2 sin^2 phi)), m/rad."""
    root = math.sqrt(1.0 - lam * lam * sin_phi * sin_phi)
    return radius * (sin_phi + lam * sin_phi * cos_phi / root)


@njit(cache=True, nogil=True, _nrt=False)
def piston_travel_m(phi: float, radius: float, conrod: float) -> float:
    """Piston travel from TDC at crank angle phi, m."""
    return piston_travel_from_trig(math.sin(phi), math.cos(phi), radius, conrod, radius / conrod)


@njit(cache=True, nogil=True, _nrt=False)
def piston_lever_m(phi: float, radius: float, conrod: float) -> float:
    """ds/dphi at crank angle phi, m/rad."""
    return piston_lever_from_trig(math.sin(phi), math.cos(phi), radius, radius / conrod)


@njit(cache=True, nogil=True, _nrt=False)
def piston_lever_slope_m(phi: float, radius: float, conrod: float) -> float:
    """d^2 s / dphi^2, m/rad^2."""
    lam = radius / conrod
    sin_phi = math.sin(phi)
    cos_phi = math.cos(phi)
    q = 1.0 - lam * lam * sin_phi * sin_phi
    root = math.sqrt(q)
    sin2 = math.sin(2.0 * phi)
    return radius * (cos_phi + lam * math.cos(2.0 * phi) / root + 0.25 * lam**3 * sin2 * sin2 / (q * root))


@njit(cache=True, nogil=True, _nrt=False)
def cylinder_volume_m3(phi: float, ep: np.ndarray) -> float:
    """V(phi) = V_c + A s(phi)."""
    return ep[EP_CLEARANCE_VOLUME_M3] + ep[EP_PISTON_AREA_M2] * piston_travel_m(
        phi, ep[EP_CRANK_RADIUS_M], ep[EP_CONROD_M]
    )


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def stroke_index(phi: float) -> int:
    """0 intake, 1 compression, 2 expansion, 3 exhaust, for phi in [0, 4 pi)."""
    k = int(phi / math.pi)
    if k > 3:
        return 3
    return k


@njit(cache=True, nogil=True, _nrt=False)
def effective_torque_nm(phi: float, indicated_torque_nm: float, ep: np.ndarray) -> float:
    """a phi*^2 exp(-b phi*) in the expansion stroke, zero elsewhere."""
    if phi < TWO_PI or phi >= 3.0 * math.pi:
        return 0.0
    x = phi - TWO_PI
    a = ep[EP_EFFECTIVE_A_PER_NM] * indicated_torque_nm
    return a * x * x * math.exp(-ep[EP_EFFECTIVE_B_PER_RAD] * x)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def effective_work_from_tdc_j(x: float, indicated_torque_nm: float, ep: np.ndarray) -> float:
    """Integral of the effective torque from firing TDC to phi* = x (rad), J: with 2 a / b^3 = 4 pi M_ind,
    4 pi M_ind (1 - exp(-b x) (1 + b x + (b x)^2 / 2))."""
    bx = ep[EP_EFFECTIVE_B_PER_RAD] * x
    return FOUR_PI * indicated_torque_nm * (1.0 - math.exp(-bx) * (1.0 + bx + 0.5 * bx * bx))


@njit(cache=True, nogil=True, _nrt=False)
def gas_pressure_pa(phi: float, charge_pressure_pa: float, ep: np.ndarray) -> float:
    """Basic (unfired) cylinder pressure, Pa absolute."""
    k = stroke_index(phi)
    if k == 0 or k == 3:
        return charge_pressure_pa
    ratio = ep[EP_BDC_VOLUME_M3] / cylinder_volume_m3(phi, ep)
    return charge_pressure_pa * ratio ** ep[EP_POLYTROPIC_EXPONENT]


@njit(cache=True, nogil=True, _nrt=False)
def basic_torque_nm(phi: float, omega_rad_s: float, charge_pressure_pa: float, ep: np.ndarray) -> float:
    """Gauge gas pressure through the crank slider plus the oscillating-mass torque (zero mean)."""
    radius = ep[EP_CRANK_RADIUS_M]
    conrod = ep[EP_CONROD_M]
    lever = piston_lever_m(phi, radius, conrod)
    gas = (gas_pressure_pa(phi, charge_pressure_pa, ep) - ep[EP_AMBIENT_PRESSURE_PA]) * ep[EP_PISTON_AREA_M2]
    slope = piston_lever_slope_m(phi, radius, conrod)
    inertial = -ep[EP_OSCILLATING_MASS_KG] * omega_rad_s * omega_rad_s * slope
    return (gas + inertial) * lever


@njit(cache=True, nogil=True, _nrt=False)
def cylinder_torque_nm(
    phi: float, omega_rad_s: float, indicated_torque_nm: float, charge_pressure_pa: float,
    friction_torque_nm: float, ep: np.ndarray,
) -> float:
    """Instantaneous cylinder torque at the crankshaft: basic + effective - this cylinder's friction."""
    return (
        basic_torque_nm(phi, omega_rad_s, charge_pressure_pa, ep)
        + effective_torque_nm(phi, indicated_torque_nm, ep)
        - friction_torque_nm
    )


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _volume_from_trig(sin_phi: float, cos_phi: float, ep: np.ndarray) -> float:
    return ep[EP_CLEARANCE_VOLUME_M3] + ep[EP_PISTON_AREA_M2] * piston_travel_from_trig(
        sin_phi, cos_phi, ep[EP_CRANK_RADIUS_M], ep[EP_CONROD_M], ep[EP_ROD_RATIO]
    )


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _polytropic_volume_power(stroke: int, volume_m3: float, ep: np.ndarray) -> float:
    """V^(1-n), which the polytropic work of a compression or expansion segment takes at its ends; 0 in
    the other strokes (unused there)."""
    if stroke == 1 or stroke == 2:
        return volume_m3 ** ep[EP_POLYTROPIC_POWER]
    return 0.0


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _segment_work_j(
    stroke: int, v_a: float, v_a_power: float, effective_a_j: float, phi_b: float, v_b: float,
    v_b_power: float, indicated_torque_nm: float, charge_pressure_pa: float, ep: np.ndarray,
) -> float:
    """Work of the gauge gas pressure (integral of (p - p_amb) dV) and, in the expansion stroke, of the
    effective torque over [phi_a, phi_b] inside one stroke; v_a_power and v_b_power are
    `_polytropic_volume_power` at its ends, effective_a_j the effective work from firing TDC to phi_a."""
    ambient = ep[EP_AMBIENT_PRESSURE_PA]
    if stroke == 0 or stroke == 3:
        return (charge_pressure_pa - ambient) * (v_b - v_a)
    # p V^n = p1 V1^n: the integral of p dV is p1 V1^n (V_b^(1-n) - V_a^(1-n)) / (1 - n)
    work = (charge_pressure_pa * ep[EP_POLYTROPIC_WORK_M3] * (v_b_power - v_a_power)
            - ambient * (v_b - v_a))
    if stroke == 2:
        work += effective_work_from_tdc_j(phi_b - TWO_PI, indicated_torque_nm, ep)
        work -= effective_a_j
    return work


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def cylinder_start_terms(phi_start: float, sin_start: float, cos_start: float, indicated_torque_nm: float,
                         ep: np.ndarray) -> tuple[float, float, float, float]:
    """What `cylinder_work_from_start_j` takes of the start angle: (piston lever, cylinder volume,
    `_polytropic_volume_power` of it, effective work from firing TDC when it lies in the expansion
    stroke, else 0). Two work integrals from the same start (a trial and the step's own) share them."""
    stroke = stroke_index(phi_start)
    volume = _volume_from_trig(sin_start, cos_start, ep)
    effective = 0.0
    if stroke == 2 and phi_start > TWO_PI:
        effective = effective_work_from_tdc_j(phi_start - TWO_PI, indicated_torque_nm, ep)
    return (piston_lever_from_trig(sin_start, cos_start, ep[EP_CRANK_RADIUS_M], ep[EP_ROD_RATIO]), volume,
            _polytropic_volume_power(stroke, volume, ep), effective)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def cylinder_work_from_start_j(
    phi_start: float, dphi: float, lever_a: float, v_a: float, v_a_power: float, effective_a_j: float,
    sin_end: float, cos_end: float, omega_rad_s: float, indicated_torque_nm: float,
    charge_pressure_pa: float, friction_torque_nm: float, ep: np.ndarray,
) -> float:
    """cylinder_work_trig_j with the start angle's terms given (`cylinder_start_terms`)."""
    lever_b = piston_lever_from_trig(sin_end, cos_end, ep[EP_CRANK_RADIUS_M], ep[EP_ROD_RATIO])
    mass = ep[EP_OSCILLATING_MASS_KG]
    work = -0.5 * mass * omega_rad_s * omega_rad_s * (lever_b * lever_b - lever_a * lever_a)
    work -= friction_torque_nm * dphi
    local = phi_start
    stroke = stroke_index(local)
    remaining = dphi
    boundary = (stroke + 1) * math.pi
    while remaining > boundary - local:
        # odd boundaries (pi, 3 pi) are BDC, even ones (2 pi, 4 pi) TDC
        v_b = ep[EP_BDC_VOLUME_M3] if stroke % 2 == 0 else ep[EP_CLEARANCE_VOLUME_M3]
        work += _segment_work_j(stroke, v_a, v_a_power, effective_a_j, boundary, v_b,
                                _polytropic_volume_power(stroke, v_b, ep), indicated_torque_nm,
                                charge_pressure_pa, ep)
        remaining -= boundary - local
        stroke = (stroke + 1) % 4
        local = stroke * math.pi
        boundary = (stroke + 1) * math.pi
        v_a = v_b
        v_a_power = _polytropic_volume_power(stroke, v_a, ep)
        effective_a_j = 0.0  # the next stroke starts at its boundary: from firing TDC in the expansion
    v_end = _volume_from_trig(sin_end, cos_end, ep)
    work += _segment_work_j(stroke, v_a, v_a_power, effective_a_j, local + remaining, v_end,
                            _polytropic_volume_power(stroke, v_end, ep), indicated_torque_nm,
                            charge_pressure_pa, ep)
    return work


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def cylinder_work_trig_j(
    phi_start: float, dphi: float, sin_start: float, cos_start: float, sin_end: float, cos_end: float,
    omega_rad_s: float, indicated_torque_nm: float, charge_pressure_pa: float, friction_torque_nm: float,
    ep: np.ndarray,
) -> float:
    """cylinder_work_j with the sines and cosines of the start and end angles given (the kernel gets them
    for every cylinder from one sin/cos of the crank angle)."""
    lever_a, v_a, v_a_power, effective_a_j = cylinder_start_terms(phi_start, sin_start, cos_start,
                                                                  indicated_torque_nm, ep)
    return cylinder_work_from_start_j(phi_start, dphi, lever_a, v_a, v_a_power, effective_a_j, sin_end,
                                      cos_end, omega_rad_s, indicated_torque_nm, charge_pressure_pa,
                                      friction_torque_nm, ep)


@njit(cache=True, nogil=True, _nrt=False)
def cylinder_work_j(
    phi_start: float, dphi: float, omega_rad_s: float, indicated_torque_nm: float,
    charge_pressure_pa: float, friction_torque_nm: float, ep: np.ndarray,
) -> float:
    """Exact work of one cylinder while the crank turns from phi_start (in [0, 4 pi)) by dphi (0 <= dphi
    < 4 pi) at constant speed, breakpoints at every stroke boundary; the effective part uses
    `indicated_torque_nm` (the value latched at the firing TDC of the expansion it belongs to)."""
    end = phi_start + dphi
    return cylinder_work_trig_j(phi_start, dphi, math.sin(phi_start), math.cos(phi_start), math.sin(end),
                                math.cos(end), omega_rad_s, indicated_torque_nm, charge_pressure_pa,
                                friction_torque_nm, ep)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def indicated_torque_from_quantity_nm(quantity_mg: float, ep: np.ndarray) -> float:
    """M_ind = eta_i q H_u / (4 pi) of one cylinder for q mg per stroke."""
    return ep[EP_INDICATED_NM_PER_MG] * quantity_mg


@njit(cache=True, nogil=True, _nrt=False)
def quantity_for_indicated_torque_mg(indicated_torque_nm: float, ep: np.ndarray) -> float:
    """The inverse of indicated_torque_from_quantity_nm."""
    return indicated_torque_nm / ep[EP_INDICATED_NM_PER_MG]


def full_load_quantity_mg(engine: Engine, engine_speed_rpm: float) -> float:
    """Quantity per cylinder and stroke whose mean crankshaft torque equals the full-load curve."""
    curves = engine.curves
    full = float(np.interp(engine_speed_rpm, curves.speed_rpm, curves.full_load_torque_nm))
    drag = float(np.interp(engine_speed_rpm, curves.speed_rpm, curves.drag_torque_nm))
    ep = engine_params(engine)
    return (full - drag) / engine.cylinders / ep[EP_INDICATED_NM_PER_MG]


def mean_crank_torque_nm(engine: Engine, quantities_mg: np.ndarray, engine_speed_rpm: float) -> float:
    """The map value of the mean crankshaft torque: sum of M_ind minus the drag-curve friction."""
    ep = engine_params(engine)
    drag = float(np.interp(engine_speed_rpm, engine.curves.speed_rpm, engine.curves.drag_torque_nm))
    return float(np.sum(quantities_mg)) * ep[EP_INDICATED_NM_PER_MG] + drag
