#!/usr/bin/env python3
"""Peer of goniod's Walter fit in scipy, for `goniod bench walter` (issue 6).

The same problem as goniod's `fit::walter`: the Walter model exactly as RADIANCE's
WalterBSDF.cal defines it, Ngan's cos^2(theta_i)- and solid-angle-weighted L2 objective,
variable projection with the linear weights (kd, ksr*f0r, ksr*(1-f0r)) and K = kst*(1-f0t)
solved by NNLS (scipy.optimize.nnls) inside every residual evaluation, and the nonlinear search
in log coordinates, ln(alpha_r) and (ln(alpha_t), ln(eta - 1)), with the same bounds, started
from the same points goniod's grid chose. The local solver is scipy.optimize.least_squares
(trust-region reflective, bounds). Everything is vectorised numpy.

Input: a little-endian float64 file of N x 8 values (ix iy iz ox oy oz value solid_angle) and a
JSON config written by the benchmark. Output: one JSON object on stdout.
Run it from its own venv (numpy + scipy, see bench/requirements-walter.txt).
"""
import argparse
import json
import math
import sys
import time

import numpy as np
from scipy.optimize import least_squares, nnls

LOG_EPS = 0.01 / math.pi
ALPHA_MIN, ALPHA_MAX = 0.0015, 1.0
ETA_M1_MIN, ETA_M1_MAX = 1e-3, 2.0


def compression(y, objective):
    t = np.maximum(y, 0.0) + LOG_EPS
    if objective == "l2":
        return np.ones_like(y)
    if objective == "log":
        return 1.0 / (t * math.log(10.0)) ** 2
    if objective == "cbrt":
        return 1.0 / (9.0 * t ** (4.0 / 3.0))
    raise ValueError(objective)


def prepare(a, exclude_above, objective):
    i, o, y, wsa = a[:, 0:3], a[:, 3:6], a[:, 6], a[:, 7]
    min_cos = max(math.cos(math.radians(exclude_above)), 1e-6)
    keep = (np.abs(i[:, 2]) >= min_cos) & (np.abs(o[:, 2]) >= min_cos)
    keep &= np.isfinite(y) & np.isfinite(wsa) & (wsa >= 0)
    i, o, y, wsa = i[keep], o[keep], y[keep], wsa[keep]
    w = wsa * i[:, 2] ** 2 * compression(y, objective)
    refl = i[:, 2] * o[:, 2] > 0
    R = {}
    ir, orr = i[refl], o[refl]
    h = ir + orr
    nf = 1.0 / np.linalg.norm(h, axis=1)
    wih = np.clip(np.sum(ir * h, axis=1) * nf, -1.0, 1.0)
    hz = h[:, 2] * nf
    R["hz2"] = hz * hz
    R["ti2"] = (1 - ir[:, 2] ** 2) / ir[:, 2] ** 2
    R["to2"] = (1 - orr[:, 2] ** 2) / orr[:, 2] ** 2
    R["inv4"] = 1.0 / (4.0 * np.abs(ir[:, 2] * orr[:, 2]))
    R["s5"] = (1.0 - wih) ** 5
    R["y"], R["sw"] = y[refl], np.sqrt(w[refl])
    T = {}
    it, ot = i[~refl], o[~refl]
    T["i"], T["o"] = it, ot
    T["ti2"] = (1 - it[:, 2] ** 2) / it[:, 2] ** 2
    T["to2"] = (1 - ot[:, 2] ** 2) / ot[:, 2] ** 2
    T["inv_izoz"] = 1.0 / np.abs(it[:, 2] * ot[:, 2])
    T["y"], T["sw"] = y[~refl], np.sqrt(w[~refl])
    return R, T, float(np.sum(wsa))


def ggx(c2, a2):
    t = c2 * (a2 - 1.0) + 1.0
    return a2 / math.pi / (t * t)


def g1t(t2, a2):
    return 2.0 / (1.0 + np.sqrt(1.0 + a2 * t2))


def refl_design(R, alpha):
    a2 = alpha * alpha
    with np.errstate(all="ignore"):
        L = ggx(R["hz2"], a2) * g1t(R["ti2"], a2) * g1t(R["to2"], a2) * R["inv4"]
    L[~np.isfinite(L)] = 0.0
    return np.column_stack([np.full_like(L, 1.0 / math.pi), L, L * R["s5"]])


def trans_lobe(T, alpha, eta):
    a2 = alpha * alpha
    with np.errstate(all="ignore"):
        h = -(T["i"] + eta * T["o"])
        nf = 1.0 / np.linalg.norm(h, axis=1)
        wih = np.sum(T["i"] * h, axis=1) * nf
        woh = np.sum(T["o"] * h, axis=1) * nf
        hz = h[:, 2] * nf
        denom = wih + eta * woh
        fres = 1.0 - (1.0 - wih) ** 5
        t = (np.abs(wih * woh) * T["inv_izoz"] * eta * eta * fres * ggx(hz * hz, a2)
             * g1t(T["ti2"], a2) * g1t(T["to2"], a2) / (denom * denom))
    t[~(np.isfinite(t) & (t > 0))] = 0.0
    return t


def refl_residual(R, u):
    X = refl_design(R, math.exp(u[0]))
    sw = R["sw"]
    c, _ = nnls(X * sw[:, None], R["y"] * sw)
    return sw * (R["y"] - X @ c), c


def trans_residual(T, x):
    t = trans_lobe(T, math.exp(x[0]), 1.0 + math.exp(x[1]))
    sw = T["sw"]
    c, _ = nnls((t * sw)[:, None], T["y"] * sw)
    return sw * (T["y"] - t * c[0]), c


def fit_component(fun, starts, lo, hi):
    best = None
    nfev = 0
    for x0 in starts:
        r = least_squares(lambda x: fun(x)[0], x0, bounds=(lo, hi), method="trf")
        nfev += r.nfev
        if best is None or r.cost < best.cost:
            best = r
    return best, nfev


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--config", required=True)
    args = ap.parse_args()
    cfg = json.load(open(args.config))
    a = np.fromfile(args.data, dtype="<f8").reshape(-1, 8)
    R, T, wsum = prepare(a, cfg["exclude_above"], cfg["objective"])

    # Objective at fixed nonlinear parameters (linear weights by NNLS), for the cross-check.
    chk = cfg["check"]
    rr, _ = refl_residual(R, [math.log(chk["alpha_r"])])
    rt, _ = trans_residual(T, [math.log(chk["alpha_t"]), math.log(chk["eta"] - 1.0)])
    check = math.sqrt((np.dot(rr, rr) + np.dot(rt, rt)) / wsum)

    t0 = time.perf_counter()
    refl_starts = [[math.log(s[0])] for s in cfg["refl_starts"]]
    trans_starts = [[math.log(s[0]), math.log(s[1] - 1.0)] for s in cfg["trans_starts"]]
    rb, nr = fit_component(lambda u: refl_residual(R, u), refl_starts,
                           [math.log(ALPHA_MIN)], [math.log(ALPHA_MAX)])
    tb, nt = fit_component(lambda x: trans_residual(T, x), trans_starts,
                           [math.log(ALPHA_MIN), math.log(ETA_M1_MIN)],
                           [math.log(ALPHA_MAX), math.log(ETA_M1_MAX)])
    seconds = time.perf_counter() - t0
    rr, c = refl_residual(R, rb.x)
    rt, k = trans_residual(T, tb.x)
    objective = math.sqrt((np.dot(rr, rr) + np.dot(rt, rt)) / wsum)
    out = {
        "check_objective": check,
        "seconds": seconds,
        "nfev": nr + nt,
        "objective": objective,
        "alpha_r": math.exp(rb.x[0]),
        "alpha_t": math.exp(tb.x[0]),
        "eta": 1.0 + math.exp(tb.x[1]),
        "kd": c[0], "a": c[1], "b": c[2], "K": k[0],
        "samples": int(len(R["y"]) + len(T["y"])),
    }
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
