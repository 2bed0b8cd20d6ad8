"""Learn layer, checkpoint migration: older checkpoints' learners brought to today's layout (version 6), in one place.

Version 6 adds the expected rule's advantage model (``NacState.action_model``, ``action_sq_ema``, control/nac.py)
and the previous action (``LearnerState.actions_prev``); :func:`migrate_v5` starts the model at zero, as in a new
run, and the previous action at the no-op (the other rules never read either).

Version 5 adds the stage-2 lift of the PCA-reduced input (``Stage2State.lift``, encoder/stage2.py); :func:`migrate_v4`
gives older files the empty lift of the full input, which is what they were trained with.

Version 4 adds the policy for the dark (``NacState.dark_theta``, control/dark.py); :func:`migrate_v3` starts it at
the checkpoint's θ, so an older run branched with ``dark_policy_step`` > 0 distils it from there, starting from the
dark policy that Eq. 10 had.

Version 3 adds the moving average of the actor's weights (``NacState.theta_average``); :func:`migrate_v2` starts it
at the checkpoint's θ, so an older run resumed or branched with ``actor_average_half_life`` > 0 averages from there.

Version 1 was written while the learner's layout still changed: files from before the trial axis hold one step
counter for all scales, one stage-2 reset flag per env, normaliser statistics and a policy stream without a trial
axis; files from before ``td_normalise`` lack E[δ²]. Version-1 files written later already have the version-2
layout, and this leaves them as they are. Version 1 is brought to 2, then 2 to 3, and so on up to 6, and version 6 is
required of every file after that, so the learner's loaders (:func:`pursuit.learn.run.load_learner_state`,
:func:`pursuit.encoder.pathway.load_state`) hold no special cases. (:func:`pursuit.encoder.gassom.load_state` still
fills in what a shipped stage-1 bases file leaves out, a per-scale step counter and the transition statistics: that
is the bases file's format, not an old checkpoint's.)
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from pursuit.world.eye import N_ACTIONS, NO_OP


def migrate_v5(data: dict[str, Any]) -> dict[str, Any]:
    """A version-5 checkpoint as version 6: the expected rule's advantage model at zero, the previous action the
    no-op."""
    out = {**data, "version": 6}
    if "learner" in data:
        learner, nac = data["learner"], data["learner"]["nac"]
        n_trials, n_features = nac["critic"].shape[0], nac["critic"].shape[1] - 1
        added = {"action_model": torch.zeros(n_trials, 2, n_features + N_ACTIONS, dtype=nac["critic"].dtype),
                 "action_sq_ema": torch.zeros_like(nac["average_reward"])}
        # a file that has them already (written by the commits that added them, before the version was raised) keeps them
        out["learner"] = {"actions_prev": torch.full((n_trials, 2), NO_OP, dtype=torch.int64), **learner,
                          "nac": {**added, **nac}}
    return out


def migrate_v4(data: dict[str, Any]) -> dict[str, Any]:
    """A version-4 checkpoint as version 5: stage 2 (where there is one) has the empty lift of the full input."""
    out = {**data, "version": 5}
    if "learner" in data and "stage2" in data["learner"]["encoder"]:
        enc = data["learner"]["encoder"]
        out["learner"] = {**data["learner"], "encoder": {**enc, "stage2": {**enc["stage2"], "lift": torch.zeros(0)}}}
    return out


def migrate_v3(data: dict[str, Any]) -> dict[str, Any]:
    """A version-3 checkpoint as version 4: the policy for the dark (``dark_policy_step``) starts at θ."""
    return _with_nac_field_at_theta(data, "dark_theta", version=4)


def migrate_v2(data: dict[str, Any]) -> dict[str, Any]:
    """A version-2 checkpoint as version 3: the moving average of θ (``actor_average_half_life``) starts at θ."""
    return _with_nac_field_at_theta(data, "theta_average", version=3)


def _with_nac_field_at_theta(data: dict[str, Any], name: str, version: int) -> dict[str, Any]:
    """``data`` at format ``version``, its controller given the new field ``name`` as a copy of its θ."""
    out = {**data, "version": version}
    if "learner" in data:
        nac = data["learner"]["nac"]
        out["learner"] = {**data["learner"], "nac": {**nac, name: nac["theta"].clone()}}
    return out


def migrate_v1(data: dict[str, Any]) -> dict[str, Any]:
    """A version-1 checkpoint (the dict :func:`pursuit.learn.checkpoint.load_checkpoint` read) as version 2."""
    out = {**data, "version": 2}
    if "learner" in data:
        out["learner"] = _learner(data["learner"])
    return out


def _learner(d: dict[str, Any]) -> dict[str, Any]:
    d = {**d, "encoder": _encoder(d["encoder"])}
    nac = d["nac"]
    if "td_sq_ema" not in nac:  # E[δ²] starts at 0, as in a new run
        d["nac"] = {**nac, "td_sq_ema": torch.zeros_like(nac["average_reward"])}
    for name in ("visual_norm", "proprio_norm"):
        norm = d[name]
        if norm["mean"].dim() == 1:  # statistics of one trial, without the trial axis
            d[name] = {**norm, "mean": norm["mean"][None], "var": norm["var"][None], "count": norm["count"].reshape(1)}
    if d["policy_gen"].dim() == 1:  # one (L,) generator state, without the trial axis
        d["policy_gen"] = d["policy_gen"][None]
    return d


def _encoder(d: dict[str, Any]) -> dict[str, Any]:
    n_scales = d["stage1"]["bases"].shape[0]

    def per_scale(counter: Tensor) -> Tensor:  # one counter for all scales -> one per scale
        return counter.reshape(-1).expand(n_scales).clone() if counter.numel() == 1 and n_scales > 1 else counter

    d = dict(d)
    for part in ("predictor", "sparse"):
        if part in d:
            d[part] = {**d[part], "step": per_scale(d[part]["step"])}
    if "stage2" in d:
        s2 = dict(d["stage2"])
        s2["cov_count"] = per_scale(s2["cov_count"])
        if s2["fresh"].dim() == 1:  # one reset flag per env -> one per env and scale
            s2["fresh"] = s2["fresh"][:, None].expand(-1, n_scales).clone()
        d["stage2"] = s2
    return d
