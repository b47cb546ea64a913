"""ECMS core (paper Eq. 19-23): minimise the Hamiltonian over a battery-power grid, vectorised.

Hamiltonian (our consistent form of Eq. 22/23, which disagree as printed)::

    H(P_bat, lambda) = m_f(P_bat) + lambda * P_bat / (eta_ref * LHV)          [g/s]

``m_f`` is the quasi-static fuel rate (g/s) of the best feasible mode at that battery power
(``phevcal.physics.quasi_static.evaluate_candidates`` resolves the modes of Eq. (1): engine on its
optimal operating line in series / power-split, speed fixed by the vehicle in parallel, engine off
in EV), ``P_bat`` the battery terminal power it really delivers (W, + = discharge), ``LHV`` the
fuel's lower heating value (J/g) and ``eta_ref`` the engine's **peak brake efficiency**
(``veh.engine_map.peak_efficiency``). With this scaling lambda = 1 prices a joule from the battery
at the fuel the engine would burn for it at its best point; lambda > 1 makes battery energy dearer
(charge-sustaining pressure), lambda < 1 cheaper.

Every candidate that breaks a component limit (``feasible`` from the kernel) or would take the SOC
outside ``[soc_min, soc_max]`` in one step is excluded. One call decides a whole batch of states
at once (arrays of shape (B,)) -- no Python loop over candidates.
"""

from __future__ import annotations

import numpy as np

from phevcal.control import _vehicle as V
from phevcal.units import GASOLINE_LHV_JPG

LAMBDA_MIN = 0.5
LAMBDA_MAX = 2.0
_INF = np.inf


def battery_power_grid_kw(veh, n: int = 81) -> np.ndarray:
    """Battery-power candidates from the charge limit to the discharge limit (kW), including 0."""
    p_min, p_max = V.p_bat_limits_kw(veh)
    g = np.linspace(p_min, p_max, int(n))
    return np.unique(np.append(g, 0.0))


def hamiltonian_gps(fuel_rate_gps, p_bat_kw, lam, eta_ref: float, lhv_jpg: float = GASOLINE_LHV_JPG):
    """H = m_f + lambda * P_bat / (eta_ref * LHV), in g/s (P_bat in kW)."""
    return fuel_rate_gps + lam * (p_bat_kw * 1e3) / (eta_ref * lhv_jpg)


def ecms_split(veh, speed_mps, accel_mps2, soc_frac, lam, *, p_bat_grid_kw=None, dt_s: float = 1.0,
               candidates=None, soc_bounds=None, eta_ref=None):
    """Best power split for each state of a batch.

    Parameters: ``speed_mps``, ``accel_mps2``, ``soc_frac``, ``lam`` scalars or arrays of shape (B,).
    ``candidates`` defaults to ``phevcal.physics.quasi_static.evaluate_candidates`` (tests may pass
    another kernel with the same signature and outputs).

    Returns a dict of arrays of shape (B,): ``p_bat_kw`` (the chosen candidate's battery power),
    ``p_bat_req_kw`` (the grid value, what is requested from the plant), ``mode``, ``eng_power_kw``,
    ``fuel_rate_gps``, ``soc_dot_per_s``, ``h_gps``, ``feasible`` (False where no candidate was
    feasible: the least-bad one is returned and the plant reports the unmet demand).
    """
    if candidates is None:
        from phevcal.physics.quasi_static import evaluate_candidates as candidates
    if p_bat_grid_kw is None:
        p_bat_grid_kw = battery_power_grid_kw(veh)
    if eta_ref is None:
        eta_ref = V.eta_ref(veh)
    lo, hi = soc_bounds if soc_bounds is not None else V.soc_limits(veh)
    v = np.atleast_1d(np.asarray(speed_mps, float))
    a = np.atleast_1d(np.asarray(accel_mps2, float))
    s = np.atleast_1d(np.asarray(soc_frac, float))
    b = max(v.size, a.size, s.size)
    v, a, s = (np.broadcast_to(x, (b,)) for x in (v, a, s))
    lam = np.broadcast_to(np.atleast_1d(np.asarray(lam, float)), (b,))
    grid = np.asarray(p_bat_grid_kw, float)[None, :]
    c = candidates(veh, v[:, None], a[:, None], grid, s[:, None])
    shape = (b, grid.shape[1])
    fuel = np.broadcast_to(c["fuel_rate_gps"], shape)
    pb = np.broadcast_to(c["p_bat_kw"], shape)
    sd = np.broadcast_to(c["soc_dot_per_s"], shape)
    feas = np.broadcast_to(c["feasible"], shape)
    s_next = s[:, None] + sd * dt_s
    ok = feas & ~((s_next < lo) & (sd < 0)) & ~((s_next > hi) & (sd > 0))
    h = hamiltonian_gps(fuel, pb, lam[:, None], eta_ref)
    h_ok = np.where(ok, h, _INF)
    any_ok = ok.any(axis=1)
    # fallback when nothing is feasible: the candidate with most engine power (least battery), so
    # that the plant meets as much demand as it can and reports the rest as unmet.
    idx = np.where(any_ok, np.argmin(h_ok, axis=1), np.argmin(np.where(feas, pb, pb + 1e9), axis=1))
    r = np.arange(b)
    out = {"p_bat_req_kw": grid[0, idx], "feasible": any_ok, "h_gps": h[r, idx], "index": idx}
    for key in ("fuel_rate_gps", "p_bat_kw", "soc_dot_per_s", "mode", "eng_power_kw"):
        arr = np.broadcast_to(c[key], shape)
        out[key] = arr[r, idx]
    return out


class CycleCandidates:
    """The candidates of every step of a *known* trace, evaluated once (arrays (T, K)) at a nominal SOC.

    Valid because the engine side of a candidate does not depend on SOC; the SOC rate of each
    candidate is recomputed at the actual SOC (battery Eq. 21) at decision time, and the battery's
    SOC-dependent power limit is re-checked. ``split(k, soc, lam)`` then costs microseconds instead
    of a kernel call; a test checks it picks the same candidate as ``ecms_split``.
    """

    def __init__(self, veh, speed_mps, accel_mps2, *, p_bat_grid_kw=None, soc_nominal_frac=0.34, candidates=None,
                 soc_dot=None, power_feasible=None, dt_s=1.0, soc_bounds=None, eta_ref=None):
        if candidates is None:
            from phevcal.physics.quasi_static import evaluate_candidates as candidates
        if soc_dot is None or power_feasible is None:
            from phevcal.physics import battery as _b
            soc_dot = soc_dot or (lambda p, s: _b.soc_dot_per_s(veh.battery, p, s))
            power_feasible = power_feasible or (lambda p, s: _b.power_feasible(veh.battery, p, s))
        self.soc_dot, self.power_feasible = soc_dot, power_feasible
        self.grid = battery_power_grid_kw(veh) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
        v = np.asarray(speed_mps, float)[:, None]
        a = np.asarray(accel_mps2, float)[:, None]
        c = candidates(veh, v, a, self.grid[None, :], np.full_like(v, soc_nominal_frac))
        shape = (v.shape[0], self.grid.size)
        self.c = {k: np.ascontiguousarray(np.broadcast_to(c[k], shape)) for k in
                  ("fuel_rate_gps", "p_bat_kw", "mode", "eng_power_kw", "feasible")}
        self.eta_ref = V.eta_ref(veh) if eta_ref is None else eta_ref
        self.lo, self.hi = soc_bounds if soc_bounds is not None else V.soc_limits(veh)
        self.dt_s = float(dt_s)

    def _ok(self, k, soc):
        c = self.c
        pb = c["p_bat_kw"][k][None, :]
        sd = np.asarray(self.soc_dot(pb, soc[:, None]), float)
        s_next = soc[:, None] + sd * self.dt_s
        ok = c["feasible"][k][None, :] & np.asarray(self.power_feasible(pb, soc[:, None]), bool)
        ok &= ~((s_next < self.lo) & (sd < 0)) & ~((s_next > self.hi) & (sd > 0))
        return pb, sd, ok

    def _pick(self, k, i, sd, ok):
        c = self.c
        r = np.arange(i.size)
        return {"index": i, "p_bat_req_kw": self.grid[i], "p_bat_kw": c["p_bat_kw"][k, i], "mode": c["mode"][k, i],
                "eng_power_kw": c["eng_power_kw"][k, i], "fuel_rate_gps": c["fuel_rate_gps"][k, i],
                "soc_dot_per_s": sd[r, i], "feasible": ok.any(axis=1)}

    def split(self, k: int, soc_frac, lam) -> dict:
        """ECMS decision at step ``k`` for SOC(s) ``soc_frac`` and lambda(s) ``lam`` (arrays (B,) out)."""
        soc = np.atleast_1d(np.asarray(soc_frac, float))
        lam = np.atleast_1d(np.asarray(lam, float))
        b = max(soc.size, lam.size)
        soc, lam = np.broadcast_to(soc, (b,)), np.broadcast_to(lam, (b,))
        pb, sd, ok = self._ok(k, soc)
        h = hamiltonian_gps(self.c["fuel_rate_gps"][k][None, :], pb, lam[:, None], self.eta_ref)
        fallback = np.argmin(np.where(self.c["feasible"][k], pb[0], pb[0] + 1e9))
        i = np.where(ok.any(axis=1), np.argmin(np.where(ok, h, _INF), axis=1), fallback)
        out = self._pick(k, i, sd, ok)
        out["h_gps"] = h[np.arange(b), i]
        return out

    def nearest_engine_power(self, k: int, soc_frac, p_eng_kw) -> dict:
        """Conventional RL's action: the feasible candidate whose engine power is nearest ``p_eng_kw``."""
        soc = np.atleast_1d(np.asarray(soc_frac, float))
        pe = np.atleast_1d(np.asarray(p_eng_kw, float))
        b = max(soc.size, pe.size)
        soc, pe = np.broadcast_to(soc, (b,)), np.broadcast_to(pe, (b,))
        pb, sd, ok = self._ok(k, soc)
        d = np.abs(self.c["eng_power_kw"][k][None, :] - pe[:, None])
        i = np.argmin(np.where(ok, d, d + 1e9), axis=1)
        return self._pick(k, i, sd, ok)


class ECMSMap:
    """Live ECMS from a candidate map precomputed over (vehicle speed, acceleration): what an ECU does.

    The route need not be known. ``evaluate_candidates`` runs once, at construction, on the nodes of a
    regular grid (``speed_step_mps`` x ``accel_step_mps2``) for every battery-power candidate; a decision
    then interpolates the candidates' fuel rate and battery power bilinearly between the four nodes
    around the state (a candidate counts as feasible only if it is feasible at each of them that carries weight: component and
    battery limits as the kernel checks them at the map's nominal SOC), recomputes the SOC rate at the
    actual SOC (Eq. 21) for the one-step SOC bounds, and minimises the same Hamiltonian as ``ecms_split``. It returns the grid battery power as the request
    and the mode of the nearest node; the plant resolves the exact operating point. Cost per decision:
    a few array operations over K candidates, independent of the physics kernel.
    """

    def __init__(self, veh, *, speed_step_mps=0.5, accel_step_mps2=0.1, speed_max_mps=45.0, accel_range_mps2=(-4.0, 4.0),
                 p_bat_grid_kw=None, candidates=None, soc_nominal_frac=0.34, dt_s=1.0, soc_bounds=None, eta_ref=None):
        if candidates is None:
            from phevcal.physics.quasi_static import evaluate_candidates as candidates
        from phevcal.physics import battery as _b
        self.veh, self.dt_s = veh, float(dt_s)
        self.grid = battery_power_grid_kw(veh) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
        self.v_nodes = np.arange(0.0, speed_max_mps + 1e-9, speed_step_mps)
        self.a_nodes = np.arange(accel_range_mps2[0], accel_range_mps2[1] + 1e-9, accel_step_mps2)
        self.dv, self.da = float(speed_step_mps), float(accel_step_mps2)
        nv, na, k = self.v_nodes.size, self.a_nodes.size, self.grid.size
        fuel = np.empty((nv, na, k))
        pb = np.empty((nv, na, k))
        feas = np.empty((nv, na, k), bool)
        mode = np.empty((nv, na, k), np.int64)
        for i, vv in enumerate(self.v_nodes):      # one kernel call per speed node (memory stays small)
            c = candidates(veh, np.full((na, 1), vv), self.a_nodes[:, None], self.grid[None, :],
                           np.full((na, 1), soc_nominal_frac))
            fuel[i] = np.broadcast_to(c["fuel_rate_gps"], (na, k))
            pb[i] = np.broadcast_to(c["p_bat_kw"], (na, k))
            feas[i] = np.broadcast_to(c["feasible"], (na, k))
            mode[i] = np.broadcast_to(c["mode"], (na, k))
        self.fuel, self.pb, self.feas, self.mode = fuel, pb, feas, mode
        self.eta_ref = V.eta_ref(veh) if eta_ref is None else eta_ref
        self.lo, self.hi = soc_bounds if soc_bounds is not None else V.soc_limits(veh)
        self._bat = veh.battery
        self._sd = _b.soc_dot_per_s

    def split(self, speed_mps: float, accel_mps2: float, soc_frac: float, lam: float) -> dict:
        """One decision (scalars in); the same keys as ``ecms_split`` for one state, as floats."""
        x = min(max(float(speed_mps) / self.dv, 0.0), self.v_nodes.size - 1.000001)
        y = min(max((float(accel_mps2) - self.a_nodes[0]) / self.da, 0.0), self.a_nodes.size - 1.000001)
        i, j = int(x), int(y)
        wx, wy = x - i, y - j
        w = ((1 - wx) * (1 - wy), (1 - wx) * wy, wx * (1 - wy), wx * wy)
        f4 = (self.fuel[i, j], self.fuel[i, j + 1], self.fuel[i + 1, j], self.fuel[i + 1, j + 1])
        p4 = (self.pb[i, j], self.pb[i, j + 1], self.pb[i + 1, j], self.pb[i + 1, j + 1])
        fuel = w[0] * f4[0] + w[1] * f4[1] + w[2] * f4[2] + w[3] * f4[3]
        pb = w[0] * p4[0] + w[1] * p4[1] + w[2] * p4[2] + w[3] * p4[3]
        n4 = (self.feas[i, j], self.feas[i, j + 1], self.feas[i + 1, j], self.feas[i + 1, j + 1])
        ok = np.ones(self.grid.size, bool)
        for wk, fk in zip(w, n4):       # feasible at every node that carries weight
            if wk > 1e-12:
                ok &= fk
        soc = float(soc_frac)
        sd = np.asarray(self._sd(self._bat, pb, soc), float)
        s_next = soc + sd * self.dt_s
        ok = ok & ~((s_next < self.lo) & (sd < 0)) & ~((s_next > self.hi) & (sd > 0))
        h = hamiltonian_gps(fuel, pb, float(lam), self.eta_ref)
        if ok.any():
            k = int(np.argmin(np.where(ok, h, _INF)))
        else:
            k = int(np.argmin(pb))
        ni = i + int(wx >= 0.5)
        nj = j + int(wy >= 0.5)
        return {"index": k, "p_bat_req_kw": float(self.grid[k]), "p_bat_kw": float(pb[k]),
                "mode": int(self.mode[ni, nj, k]), "fuel_rate_gps": float(fuel[k]), "soc_dot_per_s": float(sd[k]),
                "h_gps": float(h[k]), "feasible": bool(ok.any())}
