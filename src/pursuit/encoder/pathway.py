"""The whole visual pathway of one iteration (docs/model.md §0): windows -> patches -> stage 1 (fixed) -> reward ->
predictor (+update) -> stage 2 (+update) -> phi_v; plus the two Fig. 11 comparison pathways (docs/model.md §7).

``architecture`` picks the pathway; everything else is shared code:
* "predictive" (paper): stage 2 sees [p(t); p_hat(t)] (Eq. 3-4).
* "no_prediction" (Fig. 11C, docs/model.md §7.1): stage 2 sees [p(t); p(t-1)], i.e. a predictor frozen to the identity.
* "sparse_coding" (Fig. 11D, docs/model.md §7.2): matching pursuit on [x(t-1); x(t)], no stage 2, no predictor.
The reward (Eq. 11-12) always comes from stage 1, so it is the same for all three pathways.

The proprioceptive normalisation (phi_p, the predictor input u) is in :mod:`pursuit.encoder.features`.

Independent trials: the leading dimension B of ``encode_step`` holds B independent trials, each with its own
learned parameters. Every learned part already keeps one independent map per scale along its S axis, so B trials
are held as B·S "scales" ((B·S, ...) parameters, (1, B·S, ...) streams; :func:`stack_trials`, :func:`select_trial`).
Each trial's arithmetic is then the same as when it runs alone, and so is its result, bit for bit on a CPU.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any, Literal, NamedTuple

import torch
from torch import Tensor

from pursuit.config import ConfigError, Validated, param
from pursuit.encoder import features as feat
from pursuit.encoder import gassom as gs
from pursuit.encoder import predictor as pred
from pursuit.encoder import sparse as sc
from pursuit.encoder import stage2 as s2
from pursuit.encoder.memory_order import cat_in_memory_order
from pursuit.encoder.patches import N_PATCHES, PATCH_DIM, extract_patches

N_SCALES = 2


@dataclass(frozen=True, kw_only=True)
class EncoderConfig(Validated):
    """The visual pathway: which architecture, and the settings of its parts."""

    architecture: Literal["predictive", "no_prediction", "sparse_coding"] = param(
        "predictive", doc="paper model / Fig. 11C without prediction / Fig. 11D sparse coding"
    )
    reward: Literal["gassom", "sc_recon"] = param(
        "gassom", doc="Eq. 11-12 from stage 1 (all pathways); sc_recon: AEC reconstruction reward (sparse only)"
    )
    patch_eps: float = param(1e-4, low=0.0, low_open=True, doc="norm floor of the patch normalisation")
    stage2_form: Literal["full", "span"] = param(
        "full", doc="span: stage 2 in the exact span of its input (docs/tuning.md §9.1): 198-d without prediction (3-4x "
        "less work), 611-d with it (1.7x less)"
    )
    stage1_nodes: Literal[0, 1, 4, 16, 64, 256] = param(0, doc="0: the whole stage-1 map (256 nodes, the paper's); k²: its "
                                                        "strided k x k sub-lattice, for quick checks (docs/model.md §3.11)")
    predictor: pred.PredictorConfig = param(default_factory=pred.PredictorConfig)
    stage2: s2.Stage2Config = param(default_factory=s2.Stage2Config)
    sparse: sc.SparseConfig = param(default_factory=sc.SparseConfig)

    def _check(self) -> None:
        if self.stage2_form == "span" and self.architecture == "sparse_coding":
            raise ConfigError("stage2_form = 'span' needs a stage 2 (architecture predictive or no_prediction)")


@functools.lru_cache(maxsize=16)  # once per step in training: a validated config costs more than reusing it
def stage2_config(cfg: EncoderConfig) -> s2.Stage2Config:
    """Stage-2 settings in effect: the warm-up (waiting for the predictor to settle) only applies to "predictive";
    the span form's input map already centres x2."""
    center = cfg.stage2.center and cfg.stage2_form == "full"
    if cfg.architecture == "predictive":
        return replace(cfg.stage2, center=center)
    return replace(cfg.stage2, warmup_it=0, center=center)


@dataclass
class EncoderState:
    """Everything the encoder learns or carries between iterations (plain tensors; see :func:`state_dict`).

    Shapes are for B trials held along the scale axis (module docstring): S' = B·S.

    Attributes:
        stage1: fixed stage-1 GASSOM, bases (S',N,100,2) (the same bases repeated per trial).
        p_prev: (1,S',P,N,2) stage-1 projections p_1(t-1).
        x_prev: (1,S',P,100) patches x_1(t-1) (the sparse pathway codes patch pairs).
        fresh: (B,) bool, the image stream just broke: no reward, no learning, p(t-1) := p(t) on the next step.
        it: () int64 iterations encoded.
        predictor, stage2, sparse: the parts the architecture uses (None otherwise), S' maps each.
        stage2_lift: (S',1024,198) orthonormal V of the span form (x2/|x2| = y·Vᵀ, B_1024 = V·B_198), else None.
    """

    stage1: gs.GassomState
    p_prev: Tensor
    x_prev: Tensor
    fresh: Tensor
    it: Tensor
    predictor: pred.PredictorState | None = None
    stage2: s2.Stage2State | None = None
    sparse: sc.SparseState | None = None
    stage2_lift: Tensor | None = None


class EncoderOutput(NamedTuple):
    """One iteration's results for B trials."""

    phi_v: Tensor  # (B, 512) visual features (Eq. 5-6; sparse: mean squared MP coefficients)
    reward: Tensor  # (B,) r(t) (Eq. 11-12), 0 where ``valid`` is False
    valid: Tensor  # (B,) bool, False on the first step after a reset (no reward, no learning)
    diagnostics: dict[str, Tensor]  # (B, S) per trial and scale: pred_gain, s2_entropy, s2_switch_rate, ...


def init_encoder(cfg: EncoderConfig, gen: torch.Generator, device: str | torch.device = "cpu",
                 stage1_state: gs.GassomState | None = None) -> EncoderState:
    """Fresh encoder of one trial around a fixed stage 1 (several: :func:`stack_trials` of several).

    Args:
        cfg: encoder settings.
        gen: torch generator on ``device`` (stream ``encoder.init`` of the trial's seed).
        stage1_state: pre-trained stage-1 GASSOM (S=2, D=100); None loads the shipped bases (``cfg.stage1_nodes``:
            a sub-lattice of either, :func:`pursuit.encoder.stage1.encoder_stage1`).
    """
    from pursuit.encoder.stage1 import encoder_stage1  # scipy's import only when an encoder is made

    s1 = encoder_stage1(stage1_state, cfg.stage1_nodes, device)
    n = s1.bases.shape[1]
    st = EncoderState(
        stage1=s1, p_prev=torch.zeros(1, N_SCALES, N_PATCHES, n, 2, device=device),
        x_prev=torch.zeros(1, N_SCALES, N_PATCHES, PATCH_DIM, device=device),
        fresh=torch.ones(1, dtype=torch.bool, device=device), it=torch.zeros((), dtype=torch.int64, device=device),
    )
    if cfg.architecture == "sparse_coding":
        return replace(st, sparse=sc.init_sparse(cfg.sparse, N_SCALES, 2 * PATCH_DIM, gen, device))
    in_map, lift = _in_map(cfg, s1)
    dim = 4 * n if lift is None else lift.shape[-1]
    st2 = s2.init_stage2(stage2_config(cfg), N_SCALES, dim, 1, gen, device, N_PATCHES, in_map)
    st = replace(st, stage2=st2, stage2_lift=lift)
    if cfg.architecture == "predictive":
        st = replace(st, predictor=pred.init_predictor(cfg.predictor, N_SCALES, n, gen, device))
    return st


def _in_map(cfg: EncoderConfig, s1: gs.GassomState) -> tuple[Tensor, Tensor | None]:
    """Fixed map A (S,R,1024) from the raw stage-2 input r to x2 = [p_1..p_N, q_1..q_N] = r·A, and the lift V.

    predictive: r = [x(t), p_hat(t) flat] (R = 100 + 2N), A = blockdiag(B1, I); no_prediction: r = [x(t), x(t-1)]
    (R = 200), A = blockdiag(B1, B1), where B1 (S,100,2N) holds the stage-1 bases (p_flat = x·B1, Eq. 2).
    Span form (docs/tuning.md §9.1): r holds two zero-mean patches (or one and p_hat), so r = r·Q·Qᵀ with Q (200,198)
    (or (100 + 2N, 99 + 2N)) orthonormal, and the centred map restricted to that span, Qᵀ·A·C = U Σ Vᵀ, is Z-d
    (198, or 611 at N = 256): stage 2 runs exactly on y = r·QUΣ with bases B_1024 = V·B_Z.
    Returns (QUΣ (S,R,Z), V (S,1024,Z)).
    """
    s, n, d, k = s1.bases.shape
    b1 = s1.bases.permute(0, 2, 1, 3).reshape(s, d, n * k)
    right = torch.eye(n * k, device=b1.device).expand(s, -1, -1) if cfg.architecture == "predictive" else b1
    top = torch.cat([b1, torch.zeros(s, d, n * k, device=b1.device)], dim=-1)
    bottom = torch.cat([torch.zeros(s, right.shape[1], n * k, device=b1.device), right], dim=-1)
    a_map = torch.cat([top, bottom], dim=1)
    if cfg.stage2_form == "full":
        return a_map, None
    # r only takes values in Z = {x zero-mean, second half zero-mean patch or free p_hat}: restrict A·C to Z,
    # then take its thin SVD
    centre = torch.eye(d, dtype=torch.float64, device=b1.device) - 1.0 / d
    q1 = torch.linalg.eigh(centre)[1][:, 1:]  # (100, 99) orthonormal basis of the zero-mean patches
    second = torch.eye(n * k, dtype=torch.float64, device=b1.device) if cfg.architecture == "predictive" else q1
    q = torch.block_diag(q1, second)  # (200, 198) or (100 + 2N, 99 + 2N)
    ac = (a_map - a_map.mean(-1, keepdim=True)).double()  # row-form A·C (S,R,1024)
    u, sv, vh = torch.linalg.svd(q.T @ ac, full_matrices=False)  # (S,Z,Z), (S,Z), (S,Z,1024)
    return (q @ (u * sv[..., None, :])).float(), vh.transpose(-1, -2).float()


def stage2_bases(state: EncoderState) -> Tensor:
    """Stage-2 bases in the 1024-d x2 coordinates (S',M,1024,2), lifted from k-d (pca_dim) and Z-d (span; Fig. 5)."""
    b = state.stage2.gassom.bases
    for lift in (state.stage2.lift, state.stage2_lift):  # V_k of the PCA-reduced input, then V of the span form
        b = b if lift is None or not lift.numel() else torch.einsum("sdr,smrk->smdk", lift, b)
    return b


def _stage2_input(cfg: EncoderConfig, st: EncoderState, x: Tensor, x_prev: Tensor, p: Tensor, p_prev: Tensor,
                  u: Tensor, keep: Tensor) -> tuple[Tensor, Callable[[EncoderState], EncoderState], dict[str, Tensor]]:
    """Raw stage-2 input r (see :func:`_in_map`), the predictor's learning (a call on the state) and diagnostics;
    the predictor predicts (Eq. 3) now and learns when the call is made."""
    if cfg.architecture != "predictive":
        return torch.cat([x, x_prev], dim=-1), lambda st: st, {}
    fwd = pred.forward(st.predictor, p_prev, u)
    q = fwd.p_hat if bool(keep.all()) else torch.where(keep[:, :, None, None, None], fwd.p_hat, p)  # p after a reset
    diag = {"pred_gain": pred.prediction_gain(fwd.p_hat, p_prev, p, keep)}  # streams with a real p(t-1) only

    def learn(new: EncoderState) -> EncoderState:
        if not bool(keep.any()):
            return new
        return replace(new, predictor=pred.update_predictor(cfg.predictor, st.predictor, fwd, p_prev, p, u, keep))

    return torch.cat([x, q.flatten(-2)], dim=-1), learn, diag


def _visual(cfg: EncoderConfig, st: EncoderState, x: Tensor, x_prev: Tensor, p: Tensor, p_prev: Tensor,
            u: Tensor, keep: Tensor) -> tuple[Tensor, Tensor | None, Callable[[EncoderState], EncoderState],
                                              dict[str, Tensor]]:
    """phi_v (B,512), the optional sparse-coding reward, the learning of the learned parts (a call that applies
    it to a state) and diagnostics, from the folded (1, B·S, ...) inputs and ``keep`` (1, B·S) (module
    docstring). The sparse coder learns as it encodes (its features come from the coefficients it fits)."""
    n_trials = st.fresh.shape[0]
    if cfg.architecture == "sparse_coding":
        z = sc.patch_pairs(x, x_prev)
        out, sp = sc.sparse_step(cfg.sparse, st.sparse, z, keep)
        r = sc.recon_reward(_unfold(z, n_trials), _unfold(out.residual, n_trials)) if cfg.reward == "sc_recon" else None
        return out.features.view(n_trials, -1), r, lambda new: replace(new, sparse=sp), {}
    r, learn_predictor, diag = _stage2_input(cfg, st, x, x_prev, p, p_prev, u, keep)
    out2, learn_stage2 = s2.stage2_encode(stage2_config(cfg), st.stage2, r, keep)
    diag.update(s2_entropy=out2.entropy, s2_switch_rate=out2.switch_rate)

    def learn(new: EncoderState) -> EncoderState:
        return replace(learn_predictor(new), stage2=learn_stage2())

    return feat.visual_features(_unfold(out2.energy, n_trials)), None, learn, diag


def _fold(t: Tensor) -> Tensor:
    """(B,S,...) per trial -> (1,B·S,...) trials along the scale axis (a view)."""
    return t.reshape(1, -1, *t.shape[2:])


def _unfold(t: Tensor, n_trials: int) -> Tensor:
    """(1,B·S,...) -> (B,S,...) (a view)."""
    return t.reshape(n_trials, -1, *t.shape[2:])


def encode_step(
    cfg: EncoderConfig, state: EncoderState, windows: Tensor, u: Tensor
) -> tuple[EncoderOutput, EncoderState]:
    """One iteration of the visual pathway for B envs (docs/model.md §0, Eq. 2-6, 11-12).

    Args:
        cfg: encoder settings.
        state: state after t-1 (not mutated), of B trials.
        windows: (B, 2, 55, 55) float32 fine and coarse foveal windows at t (coarse already reduced to 55x55).
        u: (B, 12) normalised predictor input [theta_a, dtheta_a, theta_e, dtheta_e] at t (features.py).

    Returns:
        (output, new state).
    """
    out, learn = encode(cfg, state, windows, u)
    return out, learn()


def encode(
    cfg: EncoderConfig, state: EncoderState, windows: Tensor, u: Tensor
) -> tuple[EncoderOutput, Callable[[], EncoderState]]:
    """:func:`encode_step` in two parts: the output now, and the learning (predictor and stage-2 steps) as a call
    that returns the new state, so that the action can be chosen, and the world set moving, before the learning
    runs (docs/speed.md, "The render off the critical path"). ``encode(...)[1]()`` is exactly the state
    :func:`encode_step` returns."""
    n_trials = state.fresh.shape[0]
    if windows.shape[0] != n_trials or u.shape[0] != n_trials:
        raise ValueError(f"encode_step: the encoder holds {n_trials} trial(s) but got windows {tuple(windows.shape)} "
                         f"and u {tuple(u.shape)} (one row per trial)")
    x = _fold(extract_patches(windows, cfg.patch_eps))  # (1,B·S,P,D)
    p = gs.project(state.stage1, x)  # (1,B·S,P,N,2), Eq. 2
    keep = ~state.fresh  # (B,)
    keep_streams = keep.repeat_interleave(N_SCALES)[None]  # (1,B·S)
    every = bool(keep.all())  # usually no stream restarts: then no (1,B·S,P,N,2) copy by torch.where
    p_prev = state.p_prev if every else torch.where(keep_streams[:, :, None, None, None], state.p_prev, p)
    x_prev = state.x_prev if every else torch.where(keep_streams[:, :, None, None], state.x_prev, x)
    r = feat.reward(_unfold(p, n_trials), _unfold(p_prev, n_trials))  # (B,) Eq. 11-12; exactly 0 on fresh streams
    u_streams = _fold(u[:, None, :].expand(-1, N_SCALES, -1))  # (1,B·S,12)
    phi_v, r_sc, learn_parts, diag = _visual(cfg, state, x, x_prev, p, p_prev, u_streams, keep_streams)
    if r_sc is not None:
        r = torch.where(keep, r_sc, torch.zeros_like(r_sc))
    diag = {k: v.view(n_trials, N_SCALES) for k, v in diag.items()}

    def learn() -> EncoderState:
        return replace(learn_parts(state), p_prev=p, x_prev=x, fresh=torch.zeros_like(keep), it=state.it + 1)

    return EncoderOutput(phi_v=phi_v, reward=r, valid=keep, diagnostics=diag), learn


def reset_streams(state: EncoderState, mask: Tensor) -> EncoderState:
    """Break the image stream of trials ``mask`` (B,) bool (texture change, eye reset, session switch; every 500 it.).

    Their next step gives no reward, learns nothing, uses p(t-1) := p(t), and restarts the stage-2 HMM beliefs.
    """
    st = replace(state, fresh=state.fresh | mask)
    if st.stage2 is not None:
        st = replace(st, stage2=s2.reset_streams(st.stage2, mask.repeat_interleave(N_SCALES)[None]))
    return st


def encoder_report(cfg: EncoderConfig, state: EncoderState) -> dict[str, Any]:
    """Slow health numbers for periodic logging (the per-step ones are in ``EncoderOutput.diagnostics``):
    stage-2 overlap, live nodes and phase (see :func:`stage2.stage2_report`), predictor / sparse step counters."""
    rep: dict[str, Any] = {"it": int(state.it)}
    if state.stage2 is not None:
        rep.update({f"s2_{k}": v for k, v in s2.stage2_report(stage2_config(cfg), state.stage2).items()})
    if state.predictor is not None:
        rep["pred_step"] = state.predictor.step.view(-1, N_SCALES)[:, 0].tolist()
    if state.sparse is not None:
        rep["sparse_step"] = state.sparse.step.view(-1, N_SCALES)[:, 0].tolist()
    return rep


def state_dict(state: Any) -> dict[str, Any]:
    """Nested dict of plain tensors (parts that are None are left out); ``torch.load(weights_only=True)`` safe."""
    out: dict[str, Any] = {}
    for f in fields(state):
        v = getattr(state, f.name)
        if v is not None:
            out[f.name] = state_dict(v) if is_dataclass(v) else v
    return out


def load_state(d: dict[str, Any], device: str | torch.device | None = None) -> EncoderState:
    """Inverse of :func:`state_dict` (the current layout; learn/migrate.py brings older checkpoints to it)."""
    def mv(t: Tensor) -> Tensor:
        return t if device is None else t.to(device)

    top = {k: mv(v) for k, v in d.items() if isinstance(v, Tensor)}
    st = EncoderState(stage1=gs.load_state(d["stage1"], device), **top)
    if "predictor" in d:
        st = replace(st, predictor=pred.PredictorState(**{k: mv(v) for k, v in d["predictor"].items()}))
    if "sparse" in d:
        st = replace(st, sparse=sc.SparseState(**{k: mv(v) for k, v in d["sparse"].items()}))
    if "stage2" in d:
        t2 = {k: mv(v) for k, v in d["stage2"].items() if isinstance(v, Tensor)}
        st = replace(st, stage2=s2.Stage2State(gassom=gs.load_state(d["stage2"]["gassom"], device), **t2))
    return st


# Trials along the scale axis (module docstring). Each tensor field is held either along a folded axis, N_SCALES
# entries per trial ("scale", with the axis), along a trial axis, one entry per trial ("trial"), or shared by all
# trials (counters that advance in lock step). Every field is declared: a new one without a layout is an error,
# not a silent guess. Nested states are stacked field by field themselves; empty placeholders are shared.
_SCALE = ("scale", 0)
_TRIAL_LAYOUT: dict[type, dict[str, tuple[str, int]]] = {
    EncoderState: {"p_prev": ("scale", 1), "x_prev": ("scale", 1), "fresh": ("trial", 0), "it": ("shared", 0),
                   "stage2_lift": _SCALE},
    s2.Stage2State: {"belief": ("scale", 1), "fresh": ("scale", 1), "it": ("shared", 0),
                     **dict.fromkeys(("cov", "cov_count", "in_map", "whitener", "win_counts", "lift"), _SCALE)},
    gs.GassomState: dict.fromkeys(("bases", "trans", "trans_stats", "step"), _SCALE),
    pred.PredictorState: dict.fromkeys(("w1", "b1", "w2", "b2", "step"), _SCALE),
    sc.SparseState: dict.fromkeys(("dictionary", "step"), _SCALE),
}


def _layout(obj: Any, name: str, value: Tensor) -> tuple[str, int]:
    if value.numel() == 0:
        return "shared", 0
    try:
        return _TRIAL_LAYOUT[type(obj)][name]
    except KeyError:
        raise TypeError(f"{type(obj).__name__}.{name} has no trial layout: declare how trials are held in it in "
                        "encoder/pathway.py _TRIAL_LAYOUT") from None


def stack_trials(states: list[Any]) -> Any:
    """B single-trial encoder states (or any of their parts) as one state of B trials (module docstring).

    The trials must be at the same iteration (the shared counters must agree)."""
    first = states[0]
    out = {}
    for f in fields(first):
        values = [getattr(st, f.name) for st in states]
        if values[0] is None:
            out[f.name] = None
        elif is_dataclass(values[0]):
            out[f.name] = stack_trials(values)
        else:
            kind, axis = _layout(first, f.name, values[0])
            if kind == "shared":
                if any(not torch.equal(v, values[0]) for v in values[1:]):
                    raise ValueError(f"stack_trials: the trials differ in {type(first).__name__}.{f.name} "
                                     f"({[v.tolist() if v.numel() < 8 else tuple(v.shape) for v in values]}); "
                                     "trials run together must be at the same iteration")
                out[f.name] = values[0]
            else:
                out[f.name] = cat_in_memory_order(values, axis)
    return type(first)(**out)


def select_trial(state: Any, index: int) -> Any:
    """Trial ``index`` of a state of B trials as a single-trial state (copies, so it can be saved alone)."""
    out = {}
    for f in fields(state):
        value = getattr(state, f.name)
        if value is None:
            out[f.name] = None
        elif is_dataclass(value):
            out[f.name] = select_trial(value, index)
        else:
            kind, axis = _layout(state, f.name, value)
            size = {"scale": N_SCALES, "trial": 1}.get(kind)
            out[f.name] = value.clone() if size is None else value.narrow(axis, index * size, size).clone()
    return type(state)(**out)


__all__ = [
    "EncoderConfig", "EncoderOutput", "EncoderState", "encode", "encode_step", "encoder_report", "init_encoder", "load_state",
    "reset_streams", "select_trial", "stack_trials", "stage2_bases", "stage2_config", "state_dict",
]
