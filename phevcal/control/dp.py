"""Dynamic programming: the offline optimum of a known cycle (SOC the only state, coolant warm).

Representation (stated): the plant's quasi-static model (``evaluate_candidates``: engine map fuel,
best feasible mode per battery-power candidate, warm coolant), one decision per plant step over a
battery-power grid of K candidates, a SOC grid of step ``soc_step_frac`` between the battery's SOC
limits. The fuel and feasibility of a candidate are evaluated once per step at the start SOC (the
engine side does not depend on SOC); its SOC rate is exact per grid state, from the battery's
Eq. (21) tabulated on (SOC grid x battery-power table) and interpolated linearly in power.
Terminal cost: ``penalty_g_per_frac * max(0, soc_target - soc_T)`` (a final-SOC constraint:
ending below target costs far more than any fuel the deficit could save); ending above target
costs nothing extra because charging costs fuel already.

Backward recursion ``V_t(s) = min_k fuel_tk*dt + V_{t+1}(s + sdot(s, P_tk) dt)`` with linear
interpolation of V_{t+1} on the SOC grid: a numba kernel (``_backward_numba``) and a plain-numpy
reference of the same computation (``_backward_numpy``, used by the benchmark and a test).

The result is a *policy*: at replay the controller takes the plant's actual SOC at each step and
picks the candidate minimising stage cost + interpolated cost-to-go, so the split is replayed in
closed loop on the full PhysicsPlant and every strategy is scored on the same plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from phevcal.control import _vehicle as V

_BIG = 1e30


@numba.njit(cache=True, fastmath=False)
def _interp_row(row, s0, ds, n, s):
    x = (s - s0) / ds
    if x < -1e-9 or x > n - 1 + 1e-9:
        return _BIG
    if x <= 0.0:
        return row[0]
    if x >= n - 1:
        return row[n - 1]
    j = int(x)
    w = x - j
    return row[j] * (1.0 - w) + row[j + 1] * w


@numba.njit(cache=True, fastmath=True)
def _backward_numba(fuel, pf, feas, sd_tab, s0, ds, dt, vT):
    """Loop order t -> k -> i so that the inner loop runs over contiguous SOC-grid rows (SIMD-able):
    ``sd_t = sd_tab.T`` is (M, N); the next-step SOC in grid units is i + sd*dt/ds."""
    t_n, k_n = fuel.shape
    n = vT.shape[0]
    m = sd_tab.shape[1]
    sd_t = np.ascontiguousarray(sd_tab.T)
    v = np.empty((t_n + 1, n))
    v[t_n, :] = vT
    best = np.empty(n)
    scale = dt / ds
    for t in range(t_n - 1, -1, -1):
        nxt = v[t + 1]
        best[:] = _BIG
        for k in range(k_n):
            if not feas[t, k]:
                continue
            x = pf[t, k]
            j = int(x)
            if j >= m - 1:
                j = m - 2
            w = x - j
            f = fuel[t, k] * dt
            r0 = sd_t[j]
            r1 = sd_t[j + 1]
            for i in range(n):
                xi = i + (r0[i] * (1.0 - w) + r1[i] * w) * scale
                out = (xi < -1e-9) | (xi > n - 1 + 1e-9)
                xc = min(max(xi, 0.0), n - 1.0)
                j0 = min(int(xc), n - 2)
                ww = xc - j0
                c = f + nxt[j0] * (1.0 - ww) + nxt[j0 + 1] * ww + (_BIG if out else 0.0)
                best[i] = min(best[i], c)
        v[t, :] = best
    return v


def _backward_numpy(fuel, pf, feas, sd_tab, s0, ds, dt, vT):
    """Plain-numpy reference: the same recursion, vectorised over (SOC x control) per step."""
    t_n, k_n = fuel.shape
    n = vT.shape[0]
    m = sd_tab.shape[1]
    v = np.empty((t_n + 1, n))
    v[t_n] = vT
    s = s0 + ds * np.arange(n)
    for t in range(t_n - 1, -1, -1):
        j = np.minimum(pf[t].astype(np.int64), m - 2)
        w = pf[t] - j
        sd = sd_tab[:, j] * (1 - w) + sd_tab[:, j + 1] * w          # (n, k)
        x = (s[:, None] + sd * dt - s0) / ds
        inside = (x >= -1e-9) & (x <= n - 1 + 1e-9)
        xc = np.clip(x, 0, n - 1)
        j0 = np.minimum(xc.astype(np.int64), n - 2)
        ww = xc - j0
        nxt = v[t + 1]
        val = nxt[j0] * (1 - ww) + nxt[j0 + 1] * ww
        c = np.where(inside & feas[t][None, :], fuel[t][None, :] * dt + val, _BIG)
        v[t] = c.min(axis=1)
    return v


@numba.njit(cache=True, fastmath=True)
def _backward_numba_onoff(fuel, pf, feas, eng_on, sd_tab, s0, ds, dt, vT, start_g):
    """Two-state DP (SOC x engine on/off of the previous step): a candidate that runs the engine costs
    ``start_g`` more from the engine-off state. Same loop order and interpolation as _backward_numba;
    v[t, e, i] is the cost to go from SOC grid point i with the engine in state e before step t."""
    t_n, k_n = fuel.shape
    n = vT.shape[0]
    m = sd_tab.shape[1]
    sd_t = np.ascontiguousarray(sd_tab.T)
    v = np.empty((t_n + 1, 2, n))
    v[t_n, 0, :] = vT
    v[t_n, 1, :] = vT
    best0 = np.empty(n)
    best1 = np.empty(n)
    scale = dt / ds
    for t in range(t_n - 1, -1, -1):
        best0[:] = _BIG
        best1[:] = _BIG
        for k in range(k_n):
            if not feas[t, k]:
                continue
            on = eng_on[t, k]
            nxt = v[t + 1, 1] if on else v[t + 1, 0]
            extra0 = start_g if on else 0.0
            x = pf[t, k]
            j = int(x)
            if j >= m - 1:
                j = m - 2
            w = x - j
            f = fuel[t, k] * dt
            r0 = sd_t[j]
            r1 = sd_t[j + 1]
            for i in range(n):
                xi = i + (r0[i] * (1.0 - w) + r1[i] * w) * scale
                out = (xi < -1e-9) | (xi > n - 1 + 1e-9)
                xc = min(max(xi, 0.0), n - 1.0)
                j0 = min(int(xc), n - 2)
                ww = xc - j0
                c = f + nxt[j0] * (1.0 - ww) + nxt[j0 + 1] * ww + (_BIG if out else 0.0)
                best1[i] = min(best1[i], c)
                best0[i] = min(best0[i], c + extra0)
        v[t, 0, :] = best0
        v[t, 1, :] = best1
    return v


@numba.njit(cache=True)
def _policy_numba_onoff(fuel_t, pf_t, feas_t, on_t, sd_tab, s0, ds, dt, nxt0, nxt1, soc, was_on, start_g):
    k_n = fuel_t.shape[0]
    n = nxt0.shape[0]
    m = sd_tab.shape[1]
    x = (soc - s0) / ds
    if x < 0.0:
        x = 0.0
    if x > n - 1:
        x = n - 1.0
    i0 = int(x)
    if i0 >= n - 1:
        i0 = n - 2
    wi = x - i0
    best = _BIG
    best_k = -1
    for k in range(k_n):
        if not feas_t[k]:
            continue
        xp = pf_t[k]
        j = int(xp)
        if j >= m - 1:
            j = m - 2
        w = xp - j
        sd0 = sd_tab[i0, j] * (1.0 - w) + sd_tab[i0, j + 1] * w
        sd1 = sd_tab[i0 + 1, j] * (1.0 - w) + sd_tab[i0 + 1, j + 1] * w
        sd = sd0 * (1.0 - wi) + sd1 * wi
        on = on_t[k]
        c = fuel_t[k] * dt + _interp_row(nxt1 if on else nxt0, s0, ds, n, soc + sd * dt)
        if on and not was_on:
            c += start_g
        if c < best:
            best = c
            best_k = k
    return best_k, best


@numba.njit(cache=True)
def _policy_numba(fuel_t, pf_t, feas_t, sd_tab, s0, ds, dt, nxt, soc):
    k_n = fuel_t.shape[0]
    n = nxt.shape[0]
    m = sd_tab.shape[1]
    # SOC-row interpolation of the SOC-rate table at the actual SOC
    x = (soc - s0) / ds
    if x < 0.0:
        x = 0.0
    if x > n - 1:
        x = n - 1.0
    i0 = int(x)
    if i0 >= n - 1:
        i0 = n - 2
    wi = x - i0
    best = _BIG
    best_k = -1
    for k in range(k_n):
        if not feas_t[k]:
            continue
        xp = pf_t[k]
        j = int(xp)
        if j >= m - 1:
            j = m - 2
        w = xp - j
        sd0 = sd_tab[i0, j] * (1.0 - w) + sd_tab[i0, j + 1] * w
        sd1 = sd_tab[i0 + 1, j] * (1.0 - w) + sd_tab[i0 + 1, j + 1] * w
        sd = sd0 * (1.0 - wi) + sd1 * wi
        c = fuel_t[k] * dt + _interp_row(nxt, s0, ds, n, soc + sd * dt)
        if c < best:
            best = c
            best_k = k
    return best_k, best


@dataclass
class DPSolution:
    """Cost-to-go table and the per-step candidate set it was computed over."""

    value_g: np.ndarray          # (T+1, N) cost to go, g
    soc_grid: np.ndarray         # (N,)
    p_req_kw: np.ndarray         # (K,) requested battery power of each candidate
    fuel_gps: np.ndarray         # (T, K)
    p_bat_kw: np.ndarray         # (T, K) battery power the candidate really delivers
    mode: np.ndarray             # (T, K)
    feasible: np.ndarray         # (T, K)
    pf: np.ndarray               # (T, K) fractional index into the power table
    sd_tab: np.ndarray           # (N, M) SOC rate (1/s) per SOC grid point and power-table entry
    dt_s: float
    soc_target_frac: float
    wall_s: float = 0.0
    start_cost_g: float | None = None   # None: SOC-only DP; else value_g is (T+1, 2, N) over (engine off, on)

    @property
    def n_steps(self) -> int:
        return self.fuel_gps.shape[0]

    def fuel_from(self, soc_frac: float) -> float:
        """Optimal quasi-static fuel (g) from ``soc_frac`` at t=0 (terminal penalty included)."""
        s0, ds = self.soc_grid[0], self.soc_grid[1] - self.soc_grid[0]
        v0 = self.value_g[0] if self.start_cost_g is None else self.value_g[0, 0]   # engine off at key-on
        return float(_interp_row(v0, s0, ds, self.soc_grid.size, float(soc_frac)))

    def decide(self, t: int, soc_frac: float, eng_on: bool = False) -> int:
        """Index of the best candidate at step ``t`` from the actual SOC (and, for the two-state DP, the
        engine state of the previous step): closed-loop policy."""
        s0, ds = self.soc_grid[0], self.soc_grid[1] - self.soc_grid[0]
        t = min(int(t), self.n_steps - 1)
        if self.start_cost_g is None:
            k, _ = _policy_numba(self.fuel_gps[t], self.pf[t], self.feasible[t], self.sd_tab, s0, ds,
                                 self.dt_s, self.value_g[t + 1], float(soc_frac))
        else:
            k, _ = _policy_numba_onoff(self.fuel_gps[t], self.pf[t], self.feasible[t], self.mode[t] != 0,
                                       self.sd_tab, s0, ds, self.dt_s, self.value_g[t + 1, 0], self.value_g[t + 1, 1],
                                       float(soc_frac), bool(eng_on), float(self.start_cost_g))
        if k < 0:  # nothing feasible: least battery (most engine) candidate
            k = int(np.argmin(np.where(self.feasible[t], self.p_bat_kw[t], self.p_bat_kw[t] + 1e9)))
        return int(k)

    def rollout_quasi_static(self, soc0_frac: float):
        """Replay the policy on the quasi-static model itself (DP's own representation)."""
        s = float(soc0_frac)
        socs, fuel, on = [], 0.0, False
        self.starts_quasi_static = 0
        for t in range(self.n_steps):
            k = self.decide(t, s, on)
            now = bool(self.mode[t, k] != 0)
            self.starts_quasi_static += int(now and not on)
            on = now
            fuel += self.fuel_gps[t, k] * self.dt_s
            s += self._sd(s, self.pf[t, k]) * self.dt_s
            socs.append(s)
        return fuel, np.array(socs)

    def _sd(self, soc, pf):
        s0, ds = self.soc_grid[0], self.soc_grid[1] - self.soc_grid[0]
        n, m = self.sd_tab.shape
        x = min(max((soc - s0) / ds, 0.0), n - 1.0)
        i0 = min(int(x), n - 2)
        wi = x - i0
        j = min(int(pf), m - 2)
        w = pf - j
        row0 = self.sd_tab[i0, j] * (1 - w) + self.sd_tab[i0, j + 1] * w
        row1 = self.sd_tab[i0 + 1, j] * (1 - w) + self.sd_tab[i0 + 1, j + 1] * w
        return row0 * (1 - wi) + row1 * wi


def _compact_index(pb, fuel, feas):
    """(T, Kc) indices of the distinct feasible candidates of each step, -1 as padding."""
    rows = []
    for t in range(pb.shape[0]):
        ok = np.flatnonzero(feas[t])
        if ok.size == 0:
            rows.append(ok)
            continue
        key = np.round(pb[t, ok], 9) + 1j * np.round(fuel[t, ok], 12)
        _, first = np.unique(key, return_index=True)
        rows.append(ok[np.sort(first)])
    kc = max(1, max(r.size for r in rows))
    out = np.full((pb.shape[0], kc), -1, dtype=np.int64)
    for t, r in enumerate(rows):
        out[t, :r.size] = r
    return out


def start_cost_g(veh) -> float:
    """Fuel-equivalent of one engine start from the vehicle's data: the electric start energy
    (``engine.start_energy_kj``, what the plant draws from the battery per start) at the engine's peak
    efficiency, i.e. priced like the SOC correction: E / (eta_ref * LHV)."""
    from phevcal.units import GASOLINE_LHV_JPG
    e_kj = float(V._get(veh, "engine.start_energy_kj", default=0.0))
    return e_kj * 1e3 / (V.eta_ref(veh) * GASOLINE_LHV_JPG)


def default_soc_dot(veh):
    from phevcal.physics import battery

    def f(p_bat_kw, soc_frac):
        return battery.soc_dot_per_s(veh.battery, p_bat_kw, soc_frac)
    return f


def prepare(veh, speed_mps, accel_mps2, *, soc_nominal_frac: float, p_bat_grid_kw=None, n_controls: int = 161,
            candidates=None):
    """Evaluate the candidates of every step at once: arrays of shape (T, K)."""
    from phevcal.control.ecms import battery_power_grid_kw
    if candidates is None:
        from phevcal.physics.quasi_static import evaluate_candidates as candidates
    grid = battery_power_grid_kw(veh, n_controls) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
    v = np.asarray(speed_mps, float)[:, None]
    a = np.asarray(accel_mps2, float)[:, None]
    c = candidates(veh, v, a, grid[None, :], np.full_like(v, soc_nominal_frac))
    shape = (v.shape[0], grid.size)
    out = {k: np.ascontiguousarray(np.broadcast_to(c[k], shape)) for k in
           ("fuel_rate_gps", "p_bat_kw", "mode", "feasible")}
    out["p_req_kw"] = grid
    return out


def solve(veh, speed_mps, accel_mps2, *, dt_s: float = 1.0, soc0_frac: float = 0.34,
          soc_target_frac: float | None = None, soc_step_frac: float = 0.001, n_controls: int = 161,
          n_power_table: int = 401, soc_bounds=None, penalty_g_per_frac: float = 1e5, candidates=None,
          soc_dot=None, kernel: str = "numba", prepared=None, compact: bool = True,
          start_cost_g: float | None = None) -> DPSolution:
    """Solve the DP for one known trace (per-step speed and acceleration).

    ``start_cost_g``: None (default) -- SOC the only state, as described in the module docstring. A
    number -- the state is (SOC, engine on/off of the previous step) and every engine start costs that
    many grams of fuel in the objective (the quasi-static map has no start cost; the full plant does:
    start energy, dynamic fuel); the fuel the solution reports stays the map fuel, without the charge."""
    import time

    lo, hi = soc_bounds if soc_bounds is not None else V.soc_limits(veh)
    tgt = soc0_frac if soc_target_frac is None else soc_target_frac
    if not lo <= tgt <= hi:
        raise ValueError(f"target SOC {tgt} outside the SOC grid [{lo}, {hi}]")
    soc_dot = default_soc_dot(veh) if soc_dot is None else soc_dot
    prep = prepared if prepared is not None else prepare(veh, speed_mps, accel_mps2, soc_nominal_frac=soc0_frac,
                                                         n_controls=n_controls, candidates=candidates)
    n = int(round((hi - lo) / soc_step_frac)) + 1
    soc_grid = lo + soc_step_frac * np.arange(n)
    pb = prep["p_bat_kw"]
    p_tab = np.linspace(min(pb.min(), -1.0), max(pb.max(), 1.0), n_power_table)
    sd_tab = np.asarray(soc_dot(p_tab[None, :], soc_grid[:, None]), float)
    sd_tab = np.array(np.broadcast_to(sd_tab, (n, n_power_table)), dtype=float, order="C")
    bad = ~np.isfinite(sd_tab)
    sd_tab[bad] = 0.0
    pf = np.ascontiguousarray((pb - p_tab[0]) / (p_tab[1] - p_tab[0]))
    feas = np.ascontiguousarray(prep["feasible"].astype(np.bool_))
    fuel = np.ascontiguousarray(prep["fuel_rate_gps"], dtype=float)
    if compact:
        # Many candidates coincide (every grid value above the EV demand is the same engine-off point):
        # keep one of each (battery power, fuel) pair per step; the padding is infeasible.
        keep = _compact_index(pb, fuel, feas)
        rows = np.arange(pb.shape[0])[:, None]
        kidx = np.maximum(keep, 0)
        feas_c = np.ascontiguousarray(feas[rows, kidx] & (keep >= 0))
        fuel_c = np.ascontiguousarray(fuel[rows, kidx])
        pf_c = np.ascontiguousarray(pf[rows, kidx])
        on_c = np.ascontiguousarray(prep["mode"][rows, kidx] != 0)
    else:
        feas_c, fuel_c, pf_c = feas, fuel, pf
        on_c = np.ascontiguousarray(prep["mode"] != 0)
    vT = penalty_g_per_frac * np.maximum(0.0, tgt - soc_grid)
    t0 = time.perf_counter()
    if start_cost_g is not None:
        if start_cost_g < 0:
            raise ValueError(f"start cost {start_cost_g} g must be >= 0")
        val = _backward_numba_onoff(fuel_c, pf_c, feas_c, on_c, sd_tab, float(lo), float(soc_step_frac), float(dt_s),
                                    vT, float(start_cost_g))
    else:
        fn = _backward_numba if kernel == "numba" else _backward_numpy
        val = fn(fuel_c, pf_c, feas_c, sd_tab, float(lo), float(soc_step_frac), float(dt_s), vT)
    wall = time.perf_counter() - t0
    return DPSolution(val, soc_grid, prep["p_req_kw"], fuel, pb, prep["mode"], feas, pf, sd_tab, float(dt_s),
                      float(tgt), wall, None if start_cost_g is None else float(start_cost_g))
