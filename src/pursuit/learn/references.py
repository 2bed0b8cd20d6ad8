"""Learn layer, references that say what is reachable (docs/controller.md):

* **oracle**: at each step the quantised acceleration nearest the ideal one, per axis. The ideal acceleration is
  the slip just seen, v_target(t) − v_eye(t): the acceleration that cancels it if the target keeps its velocity.
  It uses ground truth the learner never sees, so it bounds what any controller on these 11 actions can do.
* **supervised actor**: the same actor network (Eq. 10) on the same frozen features, fitted by cross-entropy to
  the oracle's action on recorded closed-loop data. It is the limit of what this representation and this actor
  can do; the gap between it and the RL actor is the controller's, the gap between it and the oracle the
  features'.
* **distilled actor, proprioception alone**: the same network with φ̃_v := 0 fitted on the same samples to the
  tested actor's own sighted probabilities instead of the oracle's action. It needs no ground truth: it is what a
  policy for the dark with parameters of its own could learn from the robot's sighted behaviour.

The supervised actor's data come from trajectories drawn from their own seed (never the test set's), driven by
the oracle with a fraction ``explore`` of uniformly random actions, so that the data hold the states a lagging
eye reaches as well as those of good pursuit (a DAgger-style cover of the closed loop's states).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.control.policy import ActorConfig, ActorLayout, init_actor
from pursuit.learn.loop import ACCELERATIONS, LearnerConfig, LearnerState, learner_step, observation_tensors
from pursuit.rng import numpy_stream, torch_stream
from pursuit.senses.proprio import read_arm_as_parked
from pursuit.world.scene import WorldStep


def oracle_actions(step: WorldStep) -> np.ndarray:
    """(2,) int action indices nearest the ideal acceleration (the slip just seen), per axis [pan, tilt]."""
    slip = np.asarray(step.target_velocity_deg, float) - np.asarray(step.eye_velocity_deg, float)
    return np.abs(slip[:, None] - ACCELERATIONS[None]).argmin(-1)


@dataclass(frozen=True, kw_only=True)
class SupervisedConfig(Validated):
    """How the supervised actor is fitted."""

    n_trajectories: int = param(6, low=1, doc="recorded trajectories (their own seed, not the test set's)")
    length_it: int = param(1000, low=2, doc="iterations per recorded trajectory")
    explore: float = param(0.3, low=0.0, high=1.0, doc="fraction of uniformly random actions while recording")
    epochs: int = param(200, low=1, doc="passes of full-batch Adam over the data")
    lr: float = param(3e-3, low=0.0, low_open=True, doc="Adam step")
    weight_decay: float = param(1e-4, low=0.0, doc="L2 penalty on every weight")
    seed: int = param(7, low=0, doc="seed of the recorded trajectories and of the fit")


@dataclass
class Recording:
    """Closed-loop samples: the actor's inputs and the oracle's action."""

    phi_v: Tensor  # (N, n_visual) normalised visual features
    phi_p: Tensor  # (N, n_proprio) normalised proprioceptive features
    oracle: Tensor  # (N, 2) int64 oracle action indices
    ideal: Tensor  # (N, 2) ideal accelerations = the slip seen in this step's frames, deg/sample
    reward: Tensor | None = None  # (N,) r(t) (Eq. 11), which measures the same slip


def vision_only_readings(world, proprio: Tensor) -> Tensor:
    """The readings (B, 16) as the vision-only test gives them: the arm read as parked at the world's rest pose
    (:func:`pursuit.senses.proprio.read_arm_as_parked`), the eye's real."""
    return torch.from_numpy(read_arm_as_parked(proprio.numpy(), world.cfg.arm_rest.pose_deg))


def record(world, cfg: LearnerConfig, learner: LearnerState, cases, explore: float, seed: int,
           arm_parked: bool = False) -> Recording:
    """Drive ``cases`` (test-like trajectories) with the oracle plus ``explore`` random actions, the learner frozen
    (``cfg`` must be the frozen config), and keep what the actor would see at every step; with ``arm_parked``, what
    it sees in the vision-only test (:func:`vision_only_readings`)."""
    rng = numpy_stream(seed, "reference.explore")
    rows: dict[str, list] = {"phi_v": [], "phi_p": [], "oracle": [], "ideal": [], "reward": []}
    n_visual = cfg.controller.actor.n_visual
    for case in cases:
        st = replace(learner, policy_gens=(torch_stream(seed, "reference.policy"),))
        step = world.start_test(case.arm_deg, case.texture_index, case.distance_m, case.wrist_deg)
        for _ in range(len(case.arm_deg) - 1):
            windows, proprio, reset = observation_tensors([step])
            if arm_parked:
                proprio = vision_only_readings(world, proprio)
            decision, st = learner_step(cfg, st, windows, proprio, reset, learn=False)
            oracle = oracle_actions(step)
            if not step.reset:
                rows["phi_v"].append(st.features_prev[0, :n_visual].clone())
                rows["phi_p"].append(st.features_prev[0, n_visual:].clone())
                rows["oracle"].append(torch.from_numpy(oracle))
                rows["ideal"].append(torch.from_numpy(step.target_velocity_deg - step.eye_velocity_deg))
                rows["reward"].append(decision.reward[0].cpu())
            action = np.where(rng.random(2) < explore, rng.integers(0, len(ACCELERATIONS), 2), oracle)
            step = world.step(action)
        world.end_test()
    return Recording(*(torch.stack(rows[k]) for k in ("phi_v", "phi_p", "oracle", "ideal", "reward")))


def fit_supervised_actor(cfg: ActorConfig, data: Recording, scfg: SupervisedConfig,
                         soft_target: Tensor | None = None) -> tuple[Tensor, dict]:
    """Fit the Eq. 10 actor of both axes by cross-entropy to the oracle's actions, or with ``soft_target``
    (N, 2, 11) to those probabilities (the distilled actor), by full-batch Adam.

    Returns:
        theta (1, 2, n_params) and a summary: training cross-entropy, accuracy, and the gain (slope of the expected
        acceleration on the ideal one) per axis.
    """
    theta = init_actor(cfg, 1, torch_stream(scfg.seed, "reference.init")).requires_grad_(True)
    moments = torch.zeros_like(theta), torch.zeros_like(theta)
    target = data.oracle
    for step in range(1, scfg.epochs + 1):
        theta.grad = None
        probs = _batch_probs(cfg, theta, data)
        log_p = probs.clamp_min(1e-12).log()
        loss = -(log_p.gather(-1, target[..., None]).mean() if soft_target is None else (soft_target * log_p).sum(-1).mean())
        loss.backward()
        with torch.no_grad():
            adam_step(theta, theta.grad, moments, step, scfg.lr, scfg.weight_decay)
    with torch.no_grad():
        probs = _batch_probs(cfg, theta, data)
        expected = (probs.double() * torch.from_numpy(ACCELERATIONS)).sum(-1)
        ideal = data.ideal.double()
        gain = [float(np.polyfit(ideal[:, k].numpy(), expected[:, k].numpy(), 1)[0]) for k in range(2)]
        chosen = target if soft_target is None else soft_target.argmax(-1)
        summary = {"cross_entropy": float(loss), "accuracy": float((probs.argmax(-1) == chosen).double().mean()),
                   "gain_pan": gain[0], "gain_tilt": gain[1], "n_samples": len(target)}
    return theta.detach(), summary


def adam_step(param: Tensor, grad: Tensor, moments: tuple[Tensor, Tensor], step: int, lr: float, weight_decay: float,
              betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
    """One step of Adam with L2 weight decay (Kingma & Ba 2015), in place on ``param`` and ``moments`` (first and
    second), ``step`` counting from 1: the arithmetic of ``torch.optim.Adam``'s single-tensor CPU step, in its order
    (tested equal bit for bit). Written out because the first ``torch.optim`` optimizer of a process imports
    ``torch._dynamo``, 1-3 s, which every evaluation and study worker that fits the references paid
    (docs/speed.md, "The suite: fixed costs of a process")."""
    first, second = moments
    g = grad.add(param, alpha=weight_decay) if weight_decay != 0 else grad
    first.lerp_(g, 1 - betas[0])
    second.mul_(betas[1]).addcmul_(g, g, value=1 - betas[1])
    step_size = lr / (1 - betas[0] ** step)
    denom = (second.sqrt() / (1 - betas[1] ** step) ** 0.5).add_(eps)
    param.addcdiv_(first, denom, value=-step_size)


def policy_probs(cfg: ActorConfig, theta: Tensor, data: Recording) -> Tensor:
    """The actor ``theta`` (1, 2, n_params)'s probabilities on the recorded samples, (N, 2, 11), no gradient."""
    with torch.no_grad():
        return _batch_probs(cfg, theta, data)


def _batch_probs(cfg: ActorConfig, theta: Tensor, data: Recording) -> Tensor:
    """Eq. 9-10 for one actor (1, 2, n_params) over N samples, (N, 2, 11): the same network as
    :func:`pursuit.control.policy.actor_forward`, written with matrix products for a batch of samples."""
    w = {k: v[0] for k, v in ActorLayout.of(cfg).views(theta).items()}  # (2, ...) per axis
    h1 = torch.tanh(torch.einsum("ni,aij->naj", data.phi_v, w["W1"]) + w["b1"])
    g1 = torch.tanh(torch.einsum("ni,aij->naj", data.phi_p, w["W3"]) + w["b3"])
    g2 = torch.tanh(torch.einsum("nai,aij->naj", g1, w["W4"]) + w["b4"])
    z = torch.einsum("nai,aij->naj", h1, w["W2"]) + torch.einsum("nai,aij->naj", g2, w["W5"]) + w["b_out"]
    return torch.softmax(z / cfg.temperature, dim=-1)


def with_actor(learner: LearnerState, theta: Tensor) -> LearnerState:
    """The learner with its actor replaced by ``theta`` (1, 2, n_params) (encoder, statistics and critic kept)."""
    return replace(learner, nac=replace(learner.nac, theta=theta.to(learner.nac.theta.device)))
