"""Plain-Python reference GASSOM (loops over streams and nodes), written straight from docs/model.md §3.3–3.6."""

from __future__ import annotations

import math

import torch


def ref_project(bases, x):
    b, s, p, d = x.shape
    _, n, _, k = bases.shape
    out = torch.zeros(b, s, p, n, k)
    for bi in range(b):
        for si in range(s):
            for pi in range(p):
                for ni in range(n):
                    out[bi, si, pi, ni] = bases[si, ni].T @ x[bi, si, pi]
    return out


def ref_filter(cfg, trans, q, belief):
    beta = 1 / (2 * cfg.sigma_n**2) - 1 / (2 * cfg.sigma_w**2)
    out = torch.zeros_like(q)
    a = trans
    for idx in torch.cartesian_prod(*[torch.arange(m) for m in q.shape[:3]]):
        bi, si, pi = idx.tolist()
        e = torch.exp(beta * (q[bi, si, pi] - q[bi, si, pi].max()))
        if belief is not None and cfg.prior != "uniform":
            e = e * (belief[bi, si, pi] @ a[si])
        out[bi, si, pi] = e / e.sum()
    return out


def _gram_schmidt(b):
    cols = []
    for j in range(b.shape[1]):
        v = b[:, j].clone()
        for u in cols:
            v = v - (u @ v) * u
        cols.append(v / v.norm())
    return torch.stack(cols, 1)


def ref_update(cfg, state, x, proj, post, prev):
    b, s, p, d = x.shape
    n, k = cfg.n_nodes, cfg.k
    step = int(state.step.reshape(-1)[0])
    lr = cfg.lr0 * math.exp(-step / cfg.lr_tau) + cfg.lr_min
    sig = cfg.sigma_h0 * math.exp(-step / cfg.sigma_h_tau) + cfg.sigma_h_min
    side = math.isqrt(n)
    pos = [(i // side, i % side) for i in range(n)]
    g = torch.tensor([[math.exp(-((pi[0] - pj[0]) ** 2 + (pi[1] - pj[1]) ** 2) / (2 * sig**2)) for pj in pos] for pi in pos])
    new = state.bases.clone()
    for si in range(s):
        for ni in range(n):
            delta = torch.zeros(d, k)
            hsum = 0.0
            for bi in range(b):
                for pi in range(p):
                    gam = post[bi, si, pi]
                    h = float(g[int(gam.argmax()), ni]) if cfg.winner == "hard" else float(gam @ g[:, ni])
                    c = proj[bi, si, pi, ni]
                    r = x[bi, si, pi] - state.bases[si, ni] @ c
                    delta += h * torch.outer(r, c) / (c.norm() + 1e-8)
                    hsum += h
            if cfg.step_rule == "patch_mean":
                delta /= b * p
            elif cfg.step_rule == "per_node":
                delta /= max(1.0, hsum)
            new[si, ni] = _gram_schmidt(state.bases[si, ni] + lr * delta)
    trans = state.trans.clone()
    if cfg.prior == "learned" and prev is not None:
        a = state.trans
        for si in range(s):
            xi = torch.zeros(n, n)
            for bi in range(b):
                for pi in range(p):
                    g0, g1 = prev[bi, si, pi], post[bi, si, pi]
                    pri = g0 @ a[si]
                    for i in range(n):
                        for j in range(n):
                            xi[i, j] += g0[i] * a[si, i, j] * g1[j] / pri[j]
            stats = (1 - cfg.trans_lr) * state.trans_stats[si] + cfg.trans_lr * xi / (b * p)
            stats = stats + 1e-8 / n
            trans[si] = stats / stats.sum(1, keepdim=True)
    return new, trans
