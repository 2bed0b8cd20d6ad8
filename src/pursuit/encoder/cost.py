"""Encoder, cost: the arithmetic of one learning iteration of the visual pathway (FLOP, counted from its shapes)
and its measured time per part, which ``pursuit bench`` sets against this machine's matmul rate.

The limit of each timed part is its own GEMMs, each at the rate this machine reaches for that very shape
(:func:`record_gemms` records the products a part actually runs; :func:`gemm_rate` times that shape alone): a
part at ratio 1 would do nothing but its matrix products, each as fast as torch does it in isolation. What a part
spends beyond that is its elementwise passes, reductions and allocation (docs/speed.md, "The GEMM limit of each part").
"""

from __future__ import annotations

import glob
import re
import statistics
import time
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple

import torch
from torch import Tensor
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves

from pursuit.encoder import features as feat
from pursuit.encoder import gassom as gs
from pursuit.encoder import predictor as pred
from pursuit.encoder import sparse as sc
from pursuit.encoder import stage2 as s2
from pursuit.encoder.patches import N_PATCHES, PATCH_DIM, extract_patches
from pursuit.encoder.pathway import N_SCALES, EncoderConfig, EncoderState, encode_step, init_encoder, stage2_config


def encoder_flops(cfg: EncoderConfig) -> int:
    """Arithmetic (FLOP, multiply-add = 2) of one learning iteration for one env at the paper's sizes, with
    ``cfg.stage1_nodes`` stage-1 nodes (the shipped map's 256 when that is 0).

    Counts the matrix work: stage-1 projection, reward, predictor forward + SGD, stage-2 whitening, projection,
    HMM, basis and transition updates (or the sparse coder). Normalisations and Gram-Schmidt are O(D·N) extras.
    """
    s, p, d = N_SCALES, N_PATCHES, PATCH_DIM
    n_nodes = cfg.stage1_nodes or 256
    f = 2 * s * p * d * 2 * n_nodes + 3 * s * p * n_nodes * 2  # stage 1 (Eq. 2) + reward (Eq. 12)
    if cfg.architecture == "sparse_coding":
        c = cfg.sparse
        return f + sc.sparse_flops(s, p, 2 * d, c.n_atoms, c.n_active, c.learn)
    c2 = cfg.stage2
    r_dim = d + 2 * n_nodes if cfg.architecture == "predictive" else 2 * d
    span_dim = (d - 1) + (2 * n_nodes if cfg.architecture == "predictive" else d - 1)
    dim = 4 * n_nodes if cfg.stage2_form == "full" else span_dim
    f += s2.stage2_flops(s, p, c2.pca_dim or dim, c2.n_nodes, c2.whiten, c2.learn, r_dim)  # learns in k-d with pca_dim
    if cfg.architecture == "predictive":
        f += pred.predictor_flops(s, n_nodes, p, cfg.predictor.n_inputs, cfg.predictor.n_hidden)
    return f


def _call_times(fn, n_iter: int, device: torch.device, before: Callable[[], object] | None = None) -> list[float]:
    """Wall times (s) of ``n_iter`` calls of ``fn()`` after 3 warm-up calls, sorted (synchronised on a GPU);
    ``before()``, if given, runs untimed before each timed call."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for _ in range(3):
        fn()
    times = []
    for _ in range(n_iter):
        if before is not None:
            before()
        sync()
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return sorted(times)


def _time_ms(fn, n_iter: int, device: torch.device) -> float:
    """Wall time of ``fn()`` in ms: the 20th percentile over ``n_iter`` calls after 3 warm-up calls (robust to
    other processes on a shared machine, where the median mostly measures contention)."""
    times = _call_times(fn, n_iter, device)
    return 1e3 * times[len(times) // 5]


#: the GEMM operators and which of their arguments are the two factors
_GEMM_FACTORS = {
    torch.ops.aten.mm.default: (0, 1), torch.ops.aten.addmm.default: (1, 2),
    torch.ops.aten.bmm.default: (0, 1), torch.ops.aten.baddbmm.default: (1, 2),
    torch.ops.aten.baddbmm_.default: (1, 2),
}


class Gemm(NamedTuple):
    """One matrix product as dispatched: ``batch`` products of (m x k)(k x n), each factor with its strides (the
    layout decides the rate: a transposed view multiplies as dot products, a contiguous factor does not)."""

    batch: int
    m: int
    k: int
    n: int
    a_strides: tuple[int, ...]
    b_strides: tuple[int, ...]

    @property
    def flops(self) -> int:
        """2·batch·m·k·n (multiply-add = 2)."""
        return 2 * self.batch * self.m * self.k * self.n

    @property
    def layout(self) -> str:
        """N or T per factor: T where its rows are not contiguous (a transposed view)."""
        return "".join("N" if st[-1] == 1 else "T" for st in (self.a_strides, self.b_strides))


class _GemmRecorder(TorchDispatchMode):
    """Records every matrix product dispatched while active (after torch's own decomposition, so ``@`` and
    ``matmul`` appear as the mm/bmm they become)."""

    def __init__(self) -> None:
        super().__init__()
        self.gemms: list[Gemm] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in _GEMM_FACTORS:
            self.gemms.append(_gemm_of(func, args))
        return func(*args, **(kwargs or {}))


def _gemm_of(func, args) -> Gemm:
    """The :class:`Gemm` that a dispatched matrix product ``func(*args)`` runs."""
    i, j = _GEMM_FACTORS[func]
    a, b = args[i], args[j]
    batch = a.shape[0] if a.dim() == 3 else 1
    return Gemm(batch, a.shape[-2], a.shape[-1], b.shape[-1], a.stride(), b.stride())


class OpRecorder(_GemmRecorder):
    """Records every matrix product as :class:`_GemmRecorder` does, with ``gemm_s``, the seconds each shape took where
    it ran (a CPU product returns when done, so the clock around the call times it, with the caches as the run left
    them), and counts every other operator dispatched: ``n_views`` metadata-only ones (views, which move no data) and
    ``n_ops`` others with ``bytes``, the sum of the sizes of their tensor arguments and results (what they read and
    write, each tensor as often as it is passed)."""

    def __init__(self) -> None:
        super().__init__()
        self.n_views = self.n_ops = self.bytes = 0
        self.gemm_s: dict[Gemm, float] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in _GEMM_FACTORS:  # the clock around the product alone, not around this recorder's own work
            gemm = _gemm_of(func, args)
            self.gemms.append(gemm)
            start = time.perf_counter()
            out = func(*args, **(kwargs or {}))
            self.gemm_s[gemm] = self.gemm_s.get(gemm, 0.0) + time.perf_counter() - start
            return out
        out = func(*args, **(kwargs or {}))
        if func.is_view or func is torch.ops.aten._unsafe_view.default:  # the latter a reshape's view, untagged
            self.n_views += 1
        else:
            self.n_ops += 1
            leaves = tree_leaves((args, kwargs, out))
            self.bytes += sum(min(t.numel() * t.element_size(), t.untyped_storage().nbytes())
                              for t in leaves if isinstance(t, Tensor))
        return out


def op_floor_rates(n_iter: int = 50) -> dict[str, float]:
    """What this machine's torch needs at least per operator (caller's threads): ``op_us``, one elementwise op on
    1-element tensors with its result allocated (dispatch and allocation, no data); ``view_us``, one view; and
    ``cache_gbps``, the bandwidth of a copy that stays in cache (400 KB, the size of one predictor-sized tensor;
    the highest bandwidth any pass can have, so the floor it gives is a lower bound). Medians of ``n_iter``
    batches of 100 calls."""
    a, b = torch.ones(1), torch.ones(1)
    src = torch.ones(100_000)
    dst = torch.empty_like(src)

    def per_call_us(fn) -> float:
        def batch() -> None:
            for _ in range(100):
                fn()
        return 1e6 * statistics.median(_call_times(batch, n_iter, torch.device("cpu"))) / 100

    copy_us = per_call_us(lambda: dst.copy_(src))
    return {"op_us": per_call_us(lambda: a + b), "view_us": per_call_us(lambda: a.view(1)),
            "cache_gbps": 2 * src.numel() * src.element_size() / copy_us / 1e3}


def record_gemms(fn: Callable[[], object]) -> list[Gemm]:
    """The matrix products one call of ``fn()`` runs, in order."""
    recorder = _GemmRecorder()
    with recorder:
        fn()
    return recorder.gemms


def _factor(size: tuple[int, ...], strides: tuple[int, ...], device: torch.device) -> Tensor:
    """A random tensor of ``size`` laid out with ``strides`` (a view into a buffer just large enough)."""
    extent = 1 + sum((n - 1) * st for n, st in zip(size, strides))
    return torch.randn(extent, device=device).as_strided(size, strides)


def _product(gemm: Gemm, device: torch.device) -> Callable[[], Tensor]:
    """A call of the product ``gemm`` on random factors with its shape and layout."""
    batched = len(gemm.a_strides) == 3
    lead = (gemm.batch,) if batched else ()
    a = _factor((*lead, gemm.m, gemm.k), gemm.a_strides, device)
    b = _factor((*lead, gemm.k, gemm.n), gemm.b_strides, device)
    return partial(torch.bmm if batched else torch.mm, a, b)


def gemm_rate(gemm: Gemm, n_iter: int = 20, device: str | torch.device = "cpu") -> dict[str, float]:
    """This machine's float32 rate (GFLOP/s) for one product alone, with its shape and its factors' layout and the
    caller's threads: ``best`` (fastest call) and ``median`` of ``n_iter`` calls after 3 warm-up calls."""
    dev = torch.device(device)
    return _rates(gemm, _call_times(_product(gemm, dev), n_iter, dev))


def _rates(gemm: Gemm, times: list[float]) -> dict[str, float]:
    """GFLOP/s of the fastest and the median of sorted call times."""
    return {"best": gemm.flops / times[0] / 1e9, "median": gemm.flops / statistics.median(times) / 1e9}


def last_level_cache_bytes(default: int = 32 * 2**20) -> int:
    """The largest CPU cache this machine reports (Linux sysfs), else ``default``."""
    sizes = []
    for path in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*/size"):
        try:
            match = re.fullmatch(r"(\d+)([KMG]?)", Path(path).read_text().strip())
        except OSError:
            continue
        if match:
            sizes.append(int(match[1]) * {"": 1, "K": 2**10, "M": 2**20, "G": 2**30}[match[2]])
    return max(sizes, default=default)


def gemm_evicted_rate(gemm: Gemm, n_iter: int = 10) -> dict[str, float]:
    """:func:`gemm_rate` on a CPU with the caches emptied before each call (a buffer of twice the last-level cache
    written first): the rate of this shape when its operands come from memory, as in a training iteration, whose
    working set (stage 2's 5 MB whitener, 4 MB bases and their 4 MB update, the textures the render samples) does
    not stay in the caches between one use of a tensor and the next (docs/speed.md, "Stop 41")."""
    cpu = torch.device("cpu")
    sweep = torch.zeros(2 * last_level_cache_bytes() // 4)
    return _rates(gemm, _call_times(_product(gemm, cpu), n_iter, cpu, before=lambda: sweep.add_(1.0)))


def gemm_limits(parts: dict[str, Callable[[], object]], times_ms: dict[str, float], n_iter: int = 20,
                device: str | torch.device = "cpu") -> dict[str, dict[str, Any]]:
    """For each part with matrix products: its GEMMs with this machine's rate for each shape, its limit (the sum
    over its GEMMs of FLOP / best rate) and its measured time against that limit.

    Returns {part: {"gemms": [{"shape", "layout", "mflop", "best_gflops", "median_gflops"}], "gemm_mflop", "limit_ms",
    "ratio_to_limit", "achieved_gflops"}} (achieved: the part's GEMM FLOP over its measured time)."""
    rates: dict[Gemm, dict[str, float]] = {}
    out = {}
    for name, fn in parts.items():
        gemms = record_gemms(fn)
        if not gemms:
            continue
        for g in gemms:
            if g not in rates:
                rates[g] = gemm_rate(g, n_iter, device)
        mflop = sum(g.flops for g in gemms) / 1e6
        limit_ms = sum(g.flops / 1e9 / rates[g]["best"] for g in gemms) * 1e3
        out[name] = {
            "gemms": [{"shape": [g.batch, g.m, g.k, g.n], "layout": g.layout, "mflop": g.flops / 1e6,
                       "best_gflops": rates[g]["best"], "median_gflops": rates[g]["median"]} for g in gemms],
            "gemm_mflop": mflop, "limit_ms": limit_ms, "ratio_to_limit": times_ms[name] / limit_ms,
            "achieved_gflops": mflop / times_ms[name],
        }
    return out


def _op_floor(fn: Callable[[], object], time_ms: float, limit_ms: float) -> dict[str, float]:
    """The operators other than GEMMs that one call of ``fn()`` dispatches through torch (``ops``, ``views``, the
    ``op_mbytes`` they pass) and their ``floor_ms`` at this machine's least cost per operator and in-cache bandwidth
    (:func:`op_floor_rates`, as the training row's floor), and ``time_ms`` against ``limit_ms`` plus that floor. A
    lower bound: work outside torch's dispatch (the matching pursuit's NumPy steps) is not in it."""
    recorder, rates = OpRecorder(), op_floor_rates()
    with recorder:
        fn()
    floor = (recorder.n_ops * rates["op_us"] + recorder.n_views * rates["view_us"]) / 1e3 \
        + recorder.bytes / rates["cache_gbps"] / 1e6
    return {"ops": float(recorder.n_ops), "views": float(recorder.n_views), "op_mbytes": recorder.bytes / 1e6,
            "floor_ms": floor, "ratio_to_limit_and_floor": time_ms / (limit_ms + floor)}


def _learning_state(cfg: EncoderConfig, gen: torch.Generator, device: torch.device) -> EncoderState:
    """A random-stage-1 encoder already in the stage-2 learning phase (identity whitener, or its first k columns
    with ``stage2.pca_dim`` = k), for timing."""
    st = init_encoder(cfg, gen, device, gs.init_state(gs.GassomConfig(), N_SCALES, gen, device))
    st = replace(st, fresh=torch.zeros_like(st.fresh))
    if st.stage2 is not None:
        c2 = stage2_config(cfg)
        it = torch.full((), c2.warmup_it + c2.burnin_it + 1, dtype=torch.int64, device=device)
        st2 = replace(st.stage2, it=it, fresh=torch.zeros_like(st.stage2.fresh),
                      whitener=st.stage2.in_map.clone())  # same shape as A·C·W
        if c2.pca_dim:
            top = torch.eye(st2.whitener.shape[-1], device=device)[:, :c2.pca_dim].expand(N_SCALES, -1, -1)
            st2 = replace(st2, whitener=st2.whitener @ top, gassom=s2.restrict_bases(st2.gassom, top), lift=top)
        st = replace(st, stage2=st2)
    return st


def matmul_gflops(device: str | torch.device = "cpu", n_iter: int = 20) -> float:
    """float32 matmul throughput (GFLOP/s) at the encoder's dominant shape, (100 x 1024)(1024 x 512), 2 scales."""
    dev = torch.device(device)
    a, b = torch.randn(2, 100, 1024, device=dev), torch.randn(2, 1024, 512, device=dev)
    return 2 * 2 * 100 * 1024 * 512 / (_time_ms(lambda: torch.bmm(a, b), n_iter, dev) * 1e6)


def _bench_parts(cfg: EncoderConfig, gen: torch.Generator, dev: torch.device) -> dict[str, Any]:
    """One closure per timed component, on random inputs at the paper's sizes (B = 1, learning phase)."""
    st = _learning_state(replace(cfg, architecture="predictive", stage2_form="full"), gen, dev)
    w, u = torch.rand(1, N_SCALES, 55, 55, generator=gen, device=dev), torch.randn(1, 12, generator=gen, device=dev)
    x = extract_patches(w)
    p = gs.project(st.stage1, x)
    p_prev = p + 0.01 * torch.randn(p.shape, generator=gen, device=dev)
    keep = torch.ones(1, dtype=torch.bool, device=dev)
    gcfg = s2.gassom_config(cfg.stage2, st.stage2.gassom.bases.shape[2])
    r = torch.cat([x, p_prev.flatten(-2)], -1)
    y = s2.prepare_input(st.stage2, r, whitened=cfg.stage2.whiten)
    proj = gs.project(st.stage2.gassom, y)
    post, prior = gs.filter_with_prior(gcfg, st.stage2.gassom, gs.energy(proj), st.stage2.belief)
    sst, z = sc.init_sparse(cfg.sparse, N_SCALES, 2 * PATCH_DIM, gen, dev), sc.patch_pairs(x, x)
    full = _learning_state(cfg, gen, dev)

    def pred_step():
        fwd = pred.forward(st.predictor, p_prev, u)
        return pred.update_predictor(cfg.predictor, st.predictor, fwd, p_prev, p, u, keep)

    def s2_encode():
        yy = s2.prepare_input(st.stage2, r, whitened=cfg.stage2.whiten)
        return gs.filter(gcfg, st.stage2.gassom, gs.energy(gs.project(st.stage2.gassom, yy)), st.stage2.belief)

    return {
        "patches_ms": lambda: extract_patches(w),
        "stage1_projection_ms": lambda: gs.project(st.stage1, x),
        "reward_ms": lambda: feat.reward(p, p_prev),
        "predictor_ms": pred_step,
        "stage2_encode_ms": s2_encode,
        "stage2_update_ms": lambda: gs.update(gcfg, st.stage2.gassom, y, proj, post, st.stage2.belief, prior=prior),
        "sparse_ms": lambda: sc.sparse_step(cfg.sparse, sst, z, keep),
        "encoder_ms": lambda: encode_step(cfg, full, w, u),
    }


def bench_encoder(cfg: EncoderConfig, n_iter: int = 30, device: str | torch.device = "cpu") -> dict[str, float]:
    """Milliseconds per iteration (B = 1, paper sizes, learning phase) of each component and the whole encoder.

    Returns keys ``patches_ms``, ``stage1_projection_ms``, ``reward_ms``, ``predictor_ms`` (forward + SGD),
    ``stage2_encode_ms`` (whitening + projection + HMM, predictive input), ``stage2_update_ms`` (basis +
    transition update), ``sparse_ms`` (sparse coder step), ``encoder_ms`` (``encode_step`` of
    ``cfg.architecture``), ``encoder_mflop``, ``matmul_gflops`` and ``ratio_to_matmul`` (encoder time divided by
    the time its arithmetic takes at the measured matmul rate), and ``gemm_limits``: per part, the limit of its own
    GEMMs at this machine's rate for each shape (:func:`gemm_limits`), on a CPU for the whole encoder also its other
    operators' floor and its ratio to limit + floor (:func:`_op_floor`). Uses the caller's torch thread setting.
    """
    dev = torch.device(device)
    parts = _bench_parts(cfg, torch.Generator(device=dev).manual_seed(0), dev)
    res: dict[str, Any] = {name: _time_ms(fn, n_iter, dev) for name, fn in parts.items()}
    res["gemm_limits"] = gemm_limits(parts, res, max(n_iter, 5), dev)
    if dev.type == "cpu":
        res["gemm_limits"]["encoder_ms"].update(_op_floor(parts["encoder_ms"], res["encoder_ms"],
                                                          res["gemm_limits"]["encoder_ms"]["limit_ms"]))
    res["encoder_mflop"] = encoder_flops(cfg) / 1e6
    res["matmul_gflops"] = matmul_gflops(dev)
    res["ratio_to_matmul"] = res["encoder_ms"] / (res["encoder_mflop"] / res["matmul_gflops"])
    return res
