"""Control, actor: the eye controller network of the paper's Eq. 8-10, one network per axis (pan, tilt).

    z_k = W2ᵀ tanh(W1ᵀ φ_v + b1) + W5ᵀ tanh(W4ᵀ tanh(W3ᵀ φ_p + b3) + b4) + b_out       (Eq. 10)
    π_k = softmax(z_k / τ)                                                             (Eq. 9)

Parameters live in ONE flat tensor ``theta`` of shape (B, 2, n_params) (B independent trials, 2 axes), so the
natural actor-critic can treat θ, its compatible features ψ = ∇_θ log π(a) and the advantage weights w as plain
vectors. :class:`ActorLayout` gives named views into it. ψ is computed by explicit back-propagation (no autograd
graph per step): it is cheap, exact (tested against finite differences) and batched.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.world.eye import N_ACTIONS  # the 11 eye accelerations of Eq. 7 (world.eye.ACTIONS_DEG)

N_AXES = 2  # pan, tilt
PROPRIO_LAYERS = ("W3", "b3", "W4", "b4", "W5")  # the proprioceptive pathway of Eq. 10


@dataclass(frozen=True, kw_only=True)
class ActorConfig(Validated):
    """Shapes and initialisation of the actor (Eq. 10)."""

    n_visual: int = param(512, low=1, doc="size of phi_v (2 scales x 256 stage-2 nodes)")
    n_proprio: int = param(16, low=1, doc="size of phi_p")
    n_hidden_visual: int = param(50, low=1, doc="visual hidden layer (W1)")
    n_hidden_proprio: int = param(25, low=1, doc="both proprioceptive hidden layers (W3, W4)")
    temperature: float = param(1.0, low=0.0, low_open=True, doc="softmax temperature tau (Eq. 9)")
    output_init_scale: float = param(0.1, low=0.0, doc="output layers start at this x Xavier, so pi starts near uniform")


@dataclass(frozen=True)
class ActorLayout:
    """Offsets of each layer inside the flat parameter vector; ``views`` returns shaped views."""

    shapes: tuple[tuple[str, tuple[int, ...]], ...]

    @staticmethod
    @functools.lru_cache(maxsize=16)  # called several times per step; the layout depends on the sizes only
    def of(cfg: ActorConfig) -> "ActorLayout":
        v, p, hv, hp, a = cfg.n_visual, cfg.n_proprio, cfg.n_hidden_visual, cfg.n_hidden_proprio, N_ACTIONS
        return ActorLayout(
            (
                ("W1", (v, hv)), ("b1", (hv,)), ("W2", (hv, a)),
                ("W3", (p, hp)), ("b3", (hp,)), ("W4", (hp, hp)), ("b4", (hp,)), ("W5", (hp, a)),
                ("b_out", (a,)),
            )
        )

    @functools.cached_property
    def sizes(self) -> tuple[int, ...]:
        """Entries of each layer, in order."""
        return tuple(math.prod(s) for _, s in self.shapes)

    @property
    def n_params(self) -> int:
        return sum(self.sizes)

    def mask(self, names: tuple[str, ...]) -> Tensor:
        """(n_params,) bool, True on the entries of the named layers."""
        return torch.cat([torch.full((size,), name in names) for (name, _), size in zip(self.shapes, self.sizes)])

    def views(self, flat: Tensor) -> dict[str, Tensor]:
        """Named views of ``flat`` (..., n_params) as (..., *shape); writing into a view writes into ``flat``.

        One split into the nine layers, then a view of each: five calls per step, and slicing layer by layer cost
        twice the time (docs/speed.md, "The learner's changes at stop 38")."""
        lead = flat.shape[:-1]
        return {name: part.view(*lead, *shape)
                for (name, shape), part in zip(self.shapes, flat.split(self.sizes, -1), strict=True)}


def init_actor(cfg: ActorConfig, n_trials: int, gen: torch.Generator, device="cpu") -> Tensor:
    """Xavier-uniform weights, zero biases, output layers scaled by ``output_init_scale`` (docs/model.md §6.5).

    Returns:
        theta: (B, 2, n_params) float32.
    """
    layout = ActorLayout.of(cfg)
    theta = torch.zeros(n_trials, N_AXES, layout.n_params)
    views = layout.views(theta)
    for name, shape in layout.shapes:
        if name.startswith("W"):
            bound = math.sqrt(6.0 / (shape[0] + shape[1]))
            if name in ("W2", "W5"):
                bound *= cfg.output_init_scale
            views[name].copy_((torch.rand(views[name].shape, generator=gen) * 2 - 1) * bound)
    return theta.to(device)


@dataclass
class ActorForward:
    """Activations kept for back-propagation. Shapes: B trials, 2 axes."""

    phi_v: Tensor  # (B, n_visual)
    phi_p: Tensor  # (B, n_proprio)
    h1: Tensor  # (B, 2, n_hidden_visual)
    g1: Tensor  # (B, 2, n_hidden_proprio)
    g2: Tensor  # (B, 2, n_hidden_proprio)
    probs: Tensor  # (B, 2, 11)
    logits_visual: Tensor  # (B, 2, 11) W2ᵀh1, the visual pathway's share of z (diagnostics)
    logits_proprio: Tensor  # (B, 2, 11) W5ᵀg2, the proprioceptive pathway's share of z


def actor_forward(cfg: ActorConfig, theta: Tensor, phi_v: Tensor, phi_p: Tensor) -> ActorForward:
    """Action probabilities of both axes (Eq. 9-10).

    Args:
        theta: (B, 2, n_params) flat actor parameters.
        phi_v: (B, n_visual) normalised visual features.
        phi_p: (B, n_proprio) normalised proprioceptive features.
    """
    w = ActorLayout.of(cfg).views(theta)
    h1 = torch.tanh(_row_times(phi_v[:, None, :], w["W1"]) + w["b1"])
    g1 = torch.tanh(_row_times(phi_p[:, None, :], w["W3"]) + w["b3"])
    g2 = torch.tanh(_row_times(g1, w["W4"]) + w["b4"])
    z_visual, z_proprio = _row_times(h1, w["W2"]), _row_times(g2, w["W5"])
    z = z_visual + z_proprio + w["b_out"]
    return ActorForward(phi_v, phi_p, h1, g1, g2, torch.softmax(z / cfg.temperature, dim=-1), z_visual, z_proprio)


def _row_times(x: Tensor, w: Tensor) -> Tensor:
    """x (B,2,i) (or (B,1,i), shared by both axes) times w (B,2,i,j) -> (B,2,j), per trial and axis.

    A product and a sum, not a matmul or einsum: batched GEMMs may round a batch element differently depending on
    its position in the batch, so a trial's result would depend on the trials beside it; the elementwise product
    and a reduction over i give every (trial, axis) the same arithmetic as when it runs alone."""
    return (x[..., :, None] * w).sum(-2)


def _times_col(w: Tensor, v: Tensor) -> Tensor:
    """w (B,2,h,j) times v (B,2,j) -> (B,2,h), per trial and axis (see :func:`_row_times`)."""
    return (w * v[..., None, :]).sum(-1)


def log_prob_gradient(cfg: ActorConfig, theta: Tensor, fwd: ActorForward, actions: Tensor) -> Tensor:
    """Compatible features ψ = ∇_θ log π_k(a_k | s) of each axis, by back-propagation (docs/model.md §6.4).

    Args:
        theta: (B, 2, n_params).
        fwd: the forward pass that chose ``actions``.
        actions: (B, 2) int64 action indices.

    Returns:
        psi: (B, 2, n_params), laid out like ``theta``.
    """
    onehot = torch.nn.functional.one_hot(actions, N_ACTIONS).to(theta.dtype)
    return backprop_logits(cfg, theta, fwd, (onehot - fwd.probs) / cfg.temperature)  # d log π_a / d z


def entropy_gradient(cfg: ActorConfig, theta: Tensor, fwd: ActorForward) -> Tensor:
    """∇_θ H(π_k(· | s)) of each axis (B, 2, n_params): ∂H/∂z_i = −π_i (log π_i + H) / τ, back-propagated."""
    return backprop_logits(cfg, theta, fwd, entropy_logit_gradient(fwd.probs) / cfg.temperature)


def entropy_logit_gradient(probs: Tensor) -> Tensor:
    """τ ∂H/∂z_i = −π_i (log π_i + H) of each axis's softmax: (B, 2, 11) -> (B, 2, 11)."""
    log_p = probs.clamp_min(1e-12).log()
    h = -(probs * log_p).sum(-1, keepdim=True)
    return -probs * (log_p + h)


def log_prob_and_entropy_gradients(cfg: ActorConfig, theta: Tensor, fwd: ActorForward,
                                   actions: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`log_prob_gradient` and :func:`entropy_gradient` of the same forward pass, each (B, 2, n_params), from
    one back-propagation of their two logit gradients stacked along a leading axis: the same values bit for bit
    (tested), with half the operations (docs/speed.md, "Stop 42")."""
    onehot = torch.nn.functional.one_hot(actions, N_ACTIONS).to(theta.dtype)
    dz = torch.stack([onehot - fwd.probs, entropy_logit_gradient(fwd.probs)]) / cfg.temperature
    both = backprop_logits(cfg, theta, fwd, dz)  # (2, B, 2, n_params)
    return both[0].clone(), both[1]  # ψ is kept for the next step: its own storage, not half of both's


def backprop_logits(cfg: ActorConfig, theta: Tensor, fwd: ActorForward, dz: Tensor) -> Tensor:
    """∇_θ of Σ_i dz_i·z_i for the logits z of Eq. 10, i.e. the chain rule from a logit gradient dz (..., B, 2, 11)
    to the flat parameters (..., B, 2, n_params) (explicit back-propagation, batched per trial and axis; leading
    axes of dz give one gradient each). Each layer's gradient is written into its view of the result."""
    layout = ActorLayout.of(cfg)
    w = layout.views(theta)
    psi = theta.new_empty(dz.shape[:-1] + theta.shape[-1:])
    g = layout.views(psi)
    g["b_out"].copy_(dz)
    torch.mul(fwd.h1[..., :, None], dz[..., None, :], out=g["W2"])
    torch.mul(fwd.g2[..., :, None], dz[..., None, :], out=g["W5"])
    dh1 = _times_col(w["W2"], dz) * (1 - fwd.h1**2)
    g["b1"].copy_(dh1)
    torch.mul(fwd.phi_v[:, None, :, None], dh1[..., None, :], out=g["W1"])
    dg2 = _times_col(w["W5"], dz) * (1 - fwd.g2**2)
    g["b4"].copy_(dg2)
    torch.mul(fwd.g1[..., :, None], dg2[..., None, :], out=g["W4"])
    dg1 = _times_col(w["W4"], dg2) * (1 - fwd.g1**2)
    g["b3"].copy_(dg1)
    torch.mul(fwd.phi_p[:, None, :, None], dg1[..., None, :], out=g["W3"])
    return psi


def sample_actions(probs: Tensor, gen: torch.Generator, greedy: bool = False) -> Tensor:
    """Draw one action per axis (Eq. 8), or take the most probable one.

    Args:
        probs: (B, 2, 11).

    Returns:
        (B, 2) int64 action indices into :data:`pursuit.world.eye.ACTIONS_DEG`.
    """
    if greedy:
        return probs.argmax(dim=-1)
    # inverse-CDF sampling with one uniform per axis: a single generator call per step, reproducible
    u = torch.rand(probs.shape[:-1], generator=gen, device=probs.device, dtype=probs.dtype)
    cdf = probs.cumsum(dim=-1)
    return torch.searchsorted(cdf, u[..., None]).squeeze(-1).clamp_(max=N_ACTIONS - 1)


def entropy(probs: Tensor) -> Tensor:
    """Policy entropy per axis in nats, (B, 2)."""
    return -(probs * probs.clamp_min(1e-12).log()).sum(-1)
