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

End to end (`--files F... --out PARAMS.json`): the peer reads the pab-opto files itself (header
keys as goniod's reader, data parsed by numpy), computes each file's solid-angle weights the way
goniod does (Voronoi cells after the Lambert equal-area projection, scipy.spatial.Voronoi with
the same ring of ghost points, cells clipped exactly to the horizon disk, duplicates sharing a
cell, capped at 25 x the median), fits as above and writes a PARAMS.json-like file. Its
process wall time is the benchmark's end-to-end time.
Run it from its own venv (numpy + scipy, see bench/requirements-walter.txt).
"""
import argparse
import json
import math
import sys
import time

import numpy as np
from scipy.optimize import least_squares, nnls
from scipy.spatial import Voronoi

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


def angles_to_dir(theta, phi):
    t, p = np.radians(theta), np.radians(phi)
    st = np.sin(t)
    return np.stack([st * np.cos(p), st * np.sin(p), np.cos(t)], axis=-1)


def read_pabopto(path):
    """One pab-opto file: (incident unit vector, outgoing unit vectors, BSDF values)."""
    with open(path) as f:
        text = f.read()
    head, fmt, upphi, inc = 0, None, 0.0, [None, None]
    lines = text.split("\n")
    for line in lines:
        if not line.startswith("#"):
            break
        head += len(line) + 1
        key, _, val = line[1:].partition(" ")
        val = val.strip()
        if key == "format:":
            fmt = val.split()[-1]
        elif key == "upphi":
            upphi = float(val)
        elif key == "intheta":
            inc[0] = float(val)
        elif key == "inphi":
            inc[1] = float(val)
        elif key == "incident_angle":
            inc = [float(v) for v in val.split()[:2]]
    if fmt not in ("BSDF", "DSF", "BRDF", "BTDF") or None in inc:
        raise SystemExit(f"{path}: unsupported header")
    d = np.array(text[head:].split(), dtype=float).reshape(-1, 3)
    d = d[d[:, 0] != 90.0]
    i = angles_to_dir(np.array(inc[0]), np.array(inc[1]) + 90.0 - upphi)
    o = angles_to_dir(d[:, 0], d[:, 1] + 90.0 - upphi)
    y = d[:, 2] / np.abs(o[:, 2]) if fmt == "DSF" else d[:, 2]
    return i, o, y


DISK_R = math.sqrt(2.0)


def edge_disk_area(a, b, r):
    """Signed area of triangle (origin, a, b) intersected with the disk of radius r, per row."""
    d = b - a
    qa = np.sum(d * d, axis=1)
    qb = 2.0 * np.sum(a * d, axis=1)
    qc = np.sum(a * a, axis=1) - r * r
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(all="ignore"):
        t1 = np.where(qa > 0, (-qb - sq) / (2.0 * qa), 0.0)
        t2 = np.where(qa > 0, (-qb + sq) / (2.0 * qa), 1.0)
    ok = (qa > 0) & (disc > 0)
    t1 = np.where(ok & (t1 > 0) & (t1 < 1), t1, 0.0)
    t2 = np.where(ok & (t2 > 0) & (t2 < 1), t2, 1.0)
    total = np.zeros(len(a))
    for t0, tn in ((np.zeros(len(a)), t1), (t1, t2), (t2, np.ones(len(a)))):
        p = a + t0[:, None] * d
        q = a + tn[:, None] * d
        m = a + (0.5 * (t0 + tn))[:, None] * d
        cross = p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
        dot = np.sum(p * q, axis=1)
        inside = np.sum(m * m, axis=1) <= r * r
        seg = np.where(inside, 0.5 * cross, 0.5 * r * r * np.arctan2(cross, dot))
        total += np.where(tn > t0, seg, 0.0)
    return total


def solid_angle_weights(o, cap_factor=25.0):
    z = np.minimum(np.abs(o[:, 2]), 1.0)
    s = np.sqrt(2.0 / (1.0 + z))
    pts = np.stack([o[:, 0] * s, o[:, 1] * s], axis=1)
    uniq, inverse, counts = np.unique(pts, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    g = 2.0 * math.pi * (np.arange(64) + 0.5) / 64
    ghosts = 10.0 * DISK_R * np.stack([np.cos(g), np.sin(g)], axis=1)
    n = len(uniq)
    vor = Voronoi(np.vstack([uniq, ghosts]))
    regions = [vor.regions[k] for k in vor.point_region[:n]]
    lens = np.fromiter((len(r) for r in regions), dtype=np.int64, count=n)
    flat = np.fromiter((v for r in regions for v in r), dtype=np.int64, count=int(lens.sum()))
    owner = np.repeat(np.arange(n), lens)
    verts = vor.vertices[flat]
    ang = np.arctan2(verts[:, 1] - uniq[owner, 1], verts[:, 0] - uniq[owner, 0])
    order = np.lexsort((ang, owner))
    verts = verts[order]
    start = np.concatenate([[0], np.cumsum(lens)[:-1]])
    nxt = np.arange(len(verts)) + 1
    last = start + lens - 1
    nxt[last] = start
    area = np.zeros(n)
    np.add.at(area, owner, edge_disk_area(verts, verts[nxt], DISK_R))
    area = np.abs(area)
    cap = cap_factor * np.median(area)
    per_unique = np.minimum(area, cap) / counts
    return per_unique[inverse]


def read_files(files):
    rows = []
    for f in files:
        i, o, y = read_pabopto(f)
        w = solid_angle_weights(o)
        rows.append(np.column_stack([np.tile(i, (len(y), 1)), o, y, w]))
    return np.vstack(rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data")
    ap.add_argument("--files", nargs="+")
    ap.add_argument("--out")
    ap.add_argument("--config", required=True)
    args = ap.parse_args()
    cfg = json.load(open(args.config))
    t_read = time.perf_counter()
    if args.files:
        a = read_files(args.files)
    else:
        a = np.fromfile(args.data, dtype="<f8").reshape(-1, 8)
    read_seconds = time.perf_counter() - t_read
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
        "read_seconds": read_seconds,
    }
    if args.out:
        eta = out["eta"]
        f0t = ((eta - 1.0) / (eta + 1.0)) ** 2
        ksr = out["a"] + out["b"]
        params = {"model": "walter", "front": {
            "kd": out["kd"], "ksr": ksr, "f0r": out["a"] / ksr if ksr > 0 else 0.0,
            "alpha_r": out["alpha_r"], "kst": out["K"] / (1.0 - f0t), "eta_i": 1.0,
            "eta_o": eta, "f0t": f0t, "alpha_t": out["alpha_t"]},
            "back": None, "fit": {"samples": out["samples"], "seconds": seconds,
                                  "objective": objective, "metric": "ngan_l2"}}
        with open(args.out, "w") as f:
            json.dump(params, f, indent=2)
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
