"""Proprioceptive prediction module (paper Eq. 3, docs/model.md §4): between stage 1 and stage 2 of the visual pathway.

One small network per scale s and stage-1 node n (S x N = 2 x 256 = 512 networks), 12 -> 25 (tanh) -> 4 (linear).
Its 4 outputs form the 2x2 matrix M_{s,n}(u) that maps the previous projection of every patch onto the predicted
one: p_hat_{s,n,i}(t) = M_{s,n}(u(t)) p_{s,n,i}(t-1). All 512 networks are stacked parameter tensors applied with
batched einsums; the SGD step uses the hand-written gradient (faster than autograd at these sizes).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.encoder.reductions import pair_sum

_IDENTITY_2X2 = (1.0, 0.0, 0.0, 1.0)  # row-major [alpha, beta, gamma, delta] of Eq. 3


@dataclass(frozen=True, kw_only=True)
class PredictorConfig(Validated):
    """Settings of the 512 prediction networks (docs/model.md §4; step rule from docs/tuning.md §9.5, §10.2)."""

    n_inputs: int = param(12, low=1, doc="u = normalised [theta_a(4), dtheta_a(4), theta_e(2), dtheta_e(2)]")
    n_hidden: int = param(25, low=1, doc="tanh hidden units per network [paper]")
    step_rule: Literal["per_node", "global", "plain"] = param(
        "per_node",
        doc="per_node: eta0/(2 mean_i|p_n(t-1)|^2 (1+|h|^2+|u|^2)) (docs/tuning.md §10.2, stable); "
        "global: eta0/(2 mean|p(t-1)|^2) per scale (diverged with the better stage 1); plain: eta0",
    )
    eta0: float = param(0.3, low=0.0, doc="base SGD step (0.3 for per_node, 0.1 global, 0.05 plain)")
    power_floor: float = param(1e-6, low=0.0, low_open=True, doc="floor of 2 mean|p(t-1)|^2 in the step divisor")
    init_hidden_scale: float = param(0.2886751, low=0.0, doc="hidden weights ~ U(+-scale); default 1/sqrt(12)")
    init_out_scale: float = param(0.01, low=0.0, doc="output weights ~ U(+-scale); output bias = identity 2x2")
    learn: bool = param(True, doc="update the networks online (False: frozen, e.g. at test time)")


@dataclass
class PredictorState:
    """Learned parameters of all S x N networks (checkpointable: plain tensors).

    Attributes:
        w1: (S, N, I=12, H=25) input -> hidden weights, held in (S, I, N, H) memory order (a permuted view, see
            :func:`hidden_weights_layout`) so that the forward pass multiplies it as one GEMM per scale, no copy.
        b1: (S, N, H) hidden biases.
        w2: (S, N, H, 4) hidden -> output weights.
        b2: (S, N, 4) output biases; identity [1, 0, 0, 1] at init, so M starts as "no image motion".
        step: (S,) int64 number of updates taken per scale (the S axis may hold independent trials).
    """

    w1: Tensor
    b1: Tensor
    w2: Tensor
    b2: Tensor
    step: Tensor


class PredictorForward(NamedTuple):
    """One forward pass, kept for the update (no hidden state on any object)."""

    p_hat: Tensor  # (B, S, P, N, 2) predicted projections p_hat(t) (Eq. 3)
    hidden: Tensor  # (B, S, N, H) tanh activations
    mat: Tensor  # (B, S, N, 2, 2) the matrices M_{s,n}(u)
    p_prev_swapped: Tensor  # (B, S, P, N, 2) p(t-1) with each pair swapped, shared with the update


def init_predictor(
    cfg: PredictorConfig, n_scales: int, n_nodes: int, gen: torch.Generator, device: str | torch.device = "cpu"
) -> PredictorState:
    """Fresh networks that predict the identity map (docs/model.md §4 initialisation).

    Args:
        cfg: predictor settings.
        n_scales, n_nodes: S and N (2 and 256 in the paper).
        gen: torch generator (stream ``encoder.init``) on ``device``.
    """
    s, n, i, h = n_scales, n_nodes, cfg.n_inputs, cfg.n_hidden
    kw = dict(generator=gen, device=device, dtype=torch.float32)
    w1 = hidden_weights_layout((torch.rand(s, n, i, h, **kw) * 2 - 1) * cfg.init_hidden_scale)
    w2 = (torch.rand(s, n, h, 4, **kw) * 2 - 1) * cfg.init_out_scale
    b2 = torch.tensor(_IDENTITY_2X2, device=device).expand(s, n, 4).clone()
    return PredictorState(
        w1=w1, b1=torch.zeros(s, n, h, device=device), w2=w2, b2=b2,
        step=torch.zeros(s, dtype=torch.int64, device=device),
    )


def hidden_weights_layout(w1: Tensor) -> Tensor:
    """w1 (S,N,I,H) with the same values, held in (S,I,N,H) memory order (a permuted view of a contiguous tensor).

    The forward pass contracts the I axis for all N·H hidden units of a scale at once; in this order that is a GEMM
    on a view, where the (S,N,I,H) order made einsum copy the 600 kB of weights every step (docs/speed.md, "The
    predictor's hidden weights in GEMM order"). The SGD step's addcmul keeps the order; a w1 in any other order
    gives the same results, only slower."""
    return w1.permute(0, 2, 1, 3).contiguous().permute(0, 2, 1, 3)


def _hidden_input(u: Tensor, w1: Tensor) -> Tensor:
    """Σ_i u_i w1[s,n,i,h]: u (B,S,I), w1 (S,N,I,H) -> (B,S,N,H), one (B x I)(I x N·H) GEMM per scale."""
    b, s = u.shape[:2]
    n, h = w1.shape[1], w1.shape[3]
    weights = w1.permute(0, 2, 1, 3).reshape(s, -1, n * h)  # a view in the layout of hidden_weights_layout
    return torch.bmm(u.transpose(0, 1), weights).view(s, b, n, h).transpose(0, 1)


def _apply_2x2(m: Tensor, v: Tensor, v_swapped: Tensor) -> Tensor:
    """M·v per node for every patch: m (B,S,N,4) row-major 2x2, v (B,S,P,N,2) and v with each pair swapped
    -> (B,S,P,N,2).

    As diag(M)·v + antidiag(M)·swap(v): contiguous passes over the patches instead of multiply-adds on strided
    halves joined by a stack (measured in docs/speed.md, "The predictor's passes"); equal to them to float32
    round-off (tested).
    """
    diagonal = m[..., [0, 3]][:, :, None]  # (B,S,1,N,2): alpha, delta
    anti = m[..., [1, 2]][:, :, None]  # (B,S,1,N,2): beta, gamma
    return torch.addcmul(diagonal * v, anti, v_swapped)


def forward(state: PredictorState, p_prev: Tensor, u: Tensor) -> PredictorForward:
    """Eq. 3 for every env, scale, node and patch.

    Args:
        state: network parameters.
        p_prev: (B, S, P, N, 2) stage-1 projections p_1(t-1).
        u: (B, I) normalised proprioceptive input at t, or (B, S, I) one per scale (independent trials along S).
    """
    u = per_scale_input(u, state.w1.shape[0])
    hidden = torch.tanh(_hidden_input(u, state.w1) + state.b1)  # (B,S,N,H)
    out = torch.einsum("bsnh,snho->bsno", hidden, state.w2) + state.b2  # (B,S,N,4)
    mat = out.unflatten(-1, (2, 2))  # (B,S,N,2,2), row-major [[alpha, beta], [gamma, delta]]
    swapped = p_prev.roll(1, -1)  # roll is the swap of a size-2 axis, faster than flip; once for forward and update
    return PredictorForward(p_hat=_apply_2x2(out, p_prev, swapped), hidden=hidden, mat=mat, p_prev_swapped=swapped)


def per_scale_input(u: Tensor, n_scales: int) -> Tensor:
    """The predictor input as (B, S, I): a (B, I) input is shared by the S scales of its env."""
    return u[:, None, :].expand(-1, n_scales, -1) if u.dim() == 2 else u


def predict(state: PredictorState, p_prev: Tensor, u: Tensor) -> Tensor:
    """Predicted projections p_hat_1(t) (B, S, P, N, 2) from p_1(t-1) (B, S, P, N, 2) and u (B, I) (Eq. 3)."""
    return forward(state, p_prev, u).p_hat


def _step_size(cfg: PredictorConfig, p_prev: Tensor, hidden: Tensor, u: Tensor, w: Tensor) -> Tensor:
    """Step per network, shape (S, N, 1, 1) broadcastable onto every parameter (docs/tuning.md §9.5, §10.2).
    w (B,S): env weights of the mean per scale; u (B,S,I).

    The loss is quadratic in M with curvature 2 mean_i p pᵀ; dividing by its trace (and by the squared norms of the
    layer inputs, as normalised LMS does) makes the step scale-free, so the tiny stage-1 projections (|p|^2 ~ 0.02)
    neither stall nor blow up the update.
    """
    if cfg.step_rule == "plain":
        shape = (p_prev.shape[1], p_prev.shape[3], 1, 1)  # (S,N,1,1)
        return torch.full(shape, cfg.eta0, device=p_prev.device, dtype=p_prev.dtype)
    power = (w[:, :, None] * pair_sum(p_prev.square()).sum(2)).sum(0) / p_prev.shape[2]  # (S,N) env-weighted
    if cfg.step_rule == "global":
        power = power.mean(-1, keepdim=True).expand_as(power)  # per scale: trials along S stay independent
        return (cfg.eta0 / (2 * power).clamp_min(cfg.power_floor))[..., None, None]
    h2 = torch.einsum("bs,bsnh->sn", w, hidden.square())
    u2 = (w * u.square().sum(-1)).sum(0)[:, None]  # (S,1)
    eta = cfg.eta0 / ((2 * power).clamp_min(cfg.power_floor) * (1 + h2 + u2))
    return eta[..., None, None]


def update_predictor(
    cfg: PredictorConfig, state: PredictorState, fwd: PredictorForward, p_prev: Tensor, p: Tensor, u: Tensor,
    mask: Tensor | None = None,
) -> PredictorState:
    """One SGD step on L_{s,n} = mean_i |p_hat - p|^2 for every network (paper "Visual and Proprioceptive Features").

    The gradient is averaged over the P patches (as in the paper) and over the envs in ``mask``.

    Args:
        cfg: predictor settings (``learn=False`` returns ``state`` unchanged).
        state: parameters used to compute ``fwd``.
        fwd: :func:`forward` output at t.
        p_prev, p: (B, S, P, N, 2) projections p_1(t-1) (the one ``fwd`` was computed from) and p_1(t).
        u: (B, I) or (B, S, I) input used in ``fwd``.
        mask: (B,) bool envs or (B, S) bool streams allowed to learn (False on the first step after a reset);
            None = all. A scale without any allowed env keeps its parameters and step exactly.

    Returns:
        New state (the input is not modified).
    """
    if not cfg.learn:
        return state
    b, s, n_p = p.shape[:3]
    u = per_scale_input(u, s)
    w = torch.ones(b, s, device=p.device, dtype=p.dtype) if mask is None else mask.to(p.dtype)
    w = w[:, None].expand(-1, s) if w.dim() == 1 else w
    learns = w.sum(0) > 0  # (S,)
    w = w / w.sum(0).clamp_min(1.0)  # (B,S) env weights of the mean gradient, per scale
    err = fwd.p_hat - p  # (B,S,P,N,2)
    # Σ_i e_i p_i(t-1)ᵀ from two contiguous products over the pairs (p(t-1) and p(t-1) swapped), not four
    # products of strided halves (the same rounding)
    same, cross = (err * p_prev).sum(2), (err * fwd.p_prev_swapped).sum(2)  # (B,S,N,2): Σe0q0, Σe1q1; Σe0q1, Σe1q0
    g_mat = torch.stack([same[..., 0], cross[..., 0], cross[..., 1], same[..., 1]], -1)
    g_mat = g_mat * (2.0 / n_p)  # dL/dM = (2/P) Σ_i e_i p_i(t-1)ᵀ, row-major (B,S,N,4)
    g_pre = torch.einsum("bsno,snho->bsnh", g_mat, state.w2) * (1 - fwd.hidden.square())  # back through tanh
    eta = _step_size(cfg, p_prev, fwd.hidden, u, w)  # (S,N,1,1)
    # the step and the env weights go onto the small output-side factors first, so that each large weight tensor is
    # updated by one outer product and one pass (addcmul when one env: no (S,N,I,H) gradient is materialised)
    scale = w[..., None, None] * eta[..., 0]  # (B,S,N,1): env weight x step per network
    step_out, step_pre = scale * g_mat, scale * g_pre  # (B,S,N,4), (B,S,N,H)
    b2 = state.b2 - step_out.sum(0)
    b1 = state.b1 - step_pre.sum(0)
    if b == 1:
        w2 = torch.addcmul(state.w2, fwd.hidden[0, ..., :, None], step_out[0, ..., None, :], value=-1)
        w1 = torch.addcmul(state.w1, u[0, :, None, :, None], step_pre[0, :, :, None, :], value=-1)
    else:
        w2 = state.w2 - torch.einsum("bsnh,bsno->snho", fwd.hidden, step_out)
        w1 = state.w1 - torch.einsum("bsi,bsnh->sinh", u, step_pre).permute(0, 2, 1, 3)  # w1's memory order
    new = [w1, b1, w2, b2]
    if not bool(learns.all()):  # a scale with no sample keeps its exact parameters (the step there is not 0·finite)
        old = [state.w1, state.b1, state.w2, state.b2]
        new = [torch.where(learns.view(-1, *([1] * (o.dim() - 1))), n, o) for n, o in zip(new, old, strict=True)]
    w1, b1, w2, b2 = new
    return replace(state, w1=w1, b1=b1, w2=w2, b2=b2, step=state.step + learns.to(state.step.dtype))


def cosine(a: Tensor, b: Tensor, eps: float = 1e-24, b_sq: Tensor | None = None) -> Tensor:
    """Cosine similarity of 2-vectors along the last axis: (..., 2), (..., 2) -> (...); ``b_sq`` (...) is |b|² when
    the caller already has it (the same rounding as computing it here).

    Products on the interleaved pairs, then one strided sum per pair: a reduction over a trailing axis of size 2 is
    a slow strided kernel on a CPU, and a product of strided halves is slower than one contiguous product."""
    b_sq = pair_sum(b.square()) if b_sq is None else b_sq
    return pair_sum(a * b) * torch.rsqrt((pair_sum(a.square()) * b_sq).clamp_min(eps))


def prediction_gain(p_hat: Tensor, p_prev: Tensor, p: Tensor, mask: Tensor | None = None) -> Tensor:
    """Per-scale gain of the predictor over the identity, cos(p_hat, p) - cos(p(t-1), p) (docs/tuning.md §9.5).

    Args:
        p_hat, p_prev, p: (B, S, P, N, 2).
        mask: (B, S) bool streams to average over (None = all); a scale with none gives 0.

    Returns:
        (S,) mean over envs, patches and nodes. Compare with a zero-input control (docs/tuning.md §10.2).
    """
    p_sq = pair_sum(p.square())  # |p|², shared by both cosines
    gain = (cosine(p_hat, p, b_sq=p_sq) - cosine(p_prev, p, b_sq=p_sq)).mean(dim=(2, 3))  # (B,S)
    if mask is None:
        return gain.mean(0)
    m = mask.to(gain.dtype)
    return (gain * m).sum(0) / m.sum(0).clamp_min(1.0)


def predictor_flops(n_scales: int, n_nodes: int, n_patches: int, n_inputs: int = 12, n_hidden: int = 25) -> int:
    """Arithmetic (multiply + add = 2 FLOP) of one forward + update for one env."""
    nets = n_scales * n_nodes
    fwd = nets * (2 * n_inputs * n_hidden + 2 * n_hidden * 4 + n_patches * 2 * 4)
    bwd = nets * (n_patches * 2 * 4 * 2 + 2 * n_hidden * 4 * 2 + 2 * n_inputs * n_hidden)
    return fwd + bwd


__all__ = [
    "PredictorConfig", "PredictorForward", "PredictorState", "cosine", "forward", "hidden_weights_layout",
    "init_predictor", "predict",
    "prediction_gain", "predictor_flops", "update_predictor",
]
