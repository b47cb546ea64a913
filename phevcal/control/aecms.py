"""A-ECMS: ECMS with lambda from a PI controller on the SOC error (Musardo et al.).

    e(t)      = soc_ref - soc(t)                       (fraction)
    lambda(t) = lambda0 + Kp * e(t) + Ki * integral_0^t e dt        (Ki per second)

clipped to [LAMBDA_MIN, LAMBDA_MAX] = [0.5, 2] (the same range as RL-ECMS's action), with
conditional-integration anti-windup (the integral stops growing while the output is saturated
in the direction of the error). Vectorised: ``lam0``, ``kp``, ``ki`` may be arrays of shape (B,)
so that a whole tuning grid runs as one batched rollout.

Tuning (``tune``): a full grid over the paper's ranges (lambda0 0.5-2, Kp 2-15, Ki 0.05-0.5) on
the training cycle, scored by SOC-corrected fuel with the final SOC required within
``soc_tol_frac`` of the target; the grid and every score are returned so the search is documented.
"""

from __future__ import annotations

import numpy as np

from phevcal.control import _vehicle as V
from phevcal.control.ecms import LAMBDA_MAX, LAMBDA_MIN, battery_power_grid_kw, ecms_split

LAM0_RANGE = (0.5, 2.0)
KP_RANGE = (2.0, 15.0)
KI_RANGE = (0.05, 0.5)


class PILambda:
    """The PI equivalence-factor law (state: the integral of the SOC error)."""

    def __init__(self, lam0, kp, ki, soc_ref_frac: float, dt_s: float = 1.0):
        self.lam0 = np.atleast_1d(np.asarray(lam0, float))
        self.kp = np.atleast_1d(np.asarray(kp, float))
        self.ki = np.atleast_1d(np.asarray(ki, float))
        self.soc_ref = float(soc_ref_frac)
        self.dt_s = float(dt_s)
        self.reset()

    def reset(self):
        self.integral = np.zeros(np.broadcast_shapes(self.lam0.shape, self.kp.shape, self.ki.shape))
        return self

    def __call__(self, soc_frac):
        e = self.soc_ref - np.asarray(soc_frac, float)
        raw = self.lam0 + self.kp * e + self.ki * (self.integral + e * self.dt_s)
        lam = np.clip(raw, LAMBDA_MIN, LAMBDA_MAX)
        sat_hi = (raw > LAMBDA_MAX) & (e > 0)
        sat_lo = (raw < LAMBDA_MIN) & (e < 0)
        self.integral = np.where(sat_hi | sat_lo, self.integral, self.integral + e * self.dt_s)
        return lam


class AECMSController:
    """Supervisory controller: PI lambda -> ECMS split. ``act(obs)`` -> (p_bat_req_kw, mode_req)."""

    name = "a-ecms"

    def __init__(self, veh, lam0=1.0, kp=5.0, ki=0.1, *, soc_ref_frac=None, dt_s=1.0, p_bat_grid_kw=None,
                 candidates=None, cycle_candidates=None):
        self.veh = veh
        self.cc = cycle_candidates
        self.pi = PILambda(lam0, kp, ki, V.soc_target(veh) if soc_ref_frac is None else soc_ref_frac, dt_s)
        self.grid = battery_power_grid_kw(veh) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
        self.candidates = candidates
        self.dt_s = float(dt_s)
        self.last = {}

    def reset(self, **_):
        self.pi.reset()
        return self

    def act(self, obs):
        lam = self.pi(obs["soc_frac"])
        if self.cc is not None:   # known route: precomputed candidates of this step
            o = self.cc.split(int(obs["t_index"]), obs["soc_frac"], lam)
            o["lambda"] = lam
            self.last = o
            return o["p_bat_req_kw"], o["mode"]
        o = ecms_split(self.veh, obs["veh_speed_mps"], obs["accel_mps2"], obs["soc_frac"], lam,
                       p_bat_grid_kw=self.grid, dt_s=self.dt_s, candidates=self.candidates)
        o["lambda"] = lam
        self.last = o
        return o["p_bat_req_kw"], o["mode"]


def tune(veh, speed_mps, accel_mps2, *, soc0_frac, soc_ref_frac, dt_s=1.0, n_lam0=7, kp_values=None,
         ki_values=None, soc_tol_frac=0.01, simulate=None, score=None, cycle_candidates=None):
    """Grid search of (lambda0, Kp, Ki) on one cycle as one batched rollout.

    ``simulate(controller, soc0) -> (fuel_g (B,), soc_end (B,))`` runs the batch (default: the
    quasi-static model, see phevcal.evaluate.rollout.quasi_static_batch); ``score(fuel_g, soc_end)``
    gives the SOC-corrected fuel. Returns a dict with the best parameters and the whole table.
    """
    lam0s = np.linspace(*LAM0_RANGE, n_lam0)
    kps = np.array([2.0, 4.0, 7.0, 10.0, 15.0] if kp_values is None else kp_values, float)
    kis = np.array([0.05, 0.1, 0.2, 0.35, 0.5] if ki_values is None else ki_values, float)
    for name, vals, (lo, hi) in (("kp", kps, KP_RANGE), ("ki", kis, KI_RANGE)):
        if vals.min() < lo or vals.max() > hi:
            raise ValueError(f"{name} values {vals} outside the paper's range [{lo}, {hi}]")
    L, P, I = (x.ravel() for x in np.meshgrid(lam0s, kps, kis, indexing="ij"))
    ctrl = AECMSController(veh, L, P, I, soc_ref_frac=soc_ref_frac, dt_s=dt_s, cycle_candidates=cycle_candidates)
    fuel_g, soc_end = simulate(ctrl, soc0_frac)
    corr = score(fuel_g, soc_end)
    ok = np.abs(soc_end - soc_ref_frac) <= soc_tol_frac
    pick = np.where(ok, corr, np.inf)
    i = int(np.argmin(pick)) if ok.any() else int(np.argmin(np.abs(soc_end - soc_ref_frac)))
    table = [{"lam0": float(L[j]), "kp": float(P[j]), "ki": float(I[j]), "fuel_g": float(fuel_g[j]),
              "final_soc_frac": float(soc_end[j]), "corrected_fuel_g": float(corr[j]), "admissible": bool(ok[j])}
             for j in range(L.size)]
    return {"lam0": float(L[i]), "kp": float(P[i]), "ki": float(I[i]), "corrected_fuel_g": float(corr[i]),
            "final_soc_frac": float(soc_end[i]), "n_configs": int(L.size), "n_admissible": int(ok.sum()),
            "soc_tol_frac": soc_tol_frac, "table": table}
