"""Trainer glue of the learnable schedule: its gradient from short differentiable rollouts of the training state.

Every few PPO iterations the :class:`ScheduleUpdater` samples a few worlds of the training environment (their
joint state, their reference q̂ at their episode step, and the current torque policy's action, held over the
horizon), rolls them out through ``decap_diff.sim.diff`` (Featherstone under ``wp.Tape``, dt 0.5 ms, at most
:data:`MAX_HORIZON_S`) at the current weight and once more without the prior, and hands
``dL^/dw = (dL/dw) / L(0)``, the gradient of the tracking error relative to the prior-free one, to
:meth:`LearnableSchedule.update_from_gradient`. ``priors`` never imports ``sim``: the gradient crosses here.

The twin takes the training simulator's armature floor (``sim.min_armature``), holds its torque over one training
step and reads its figures from ``train.learnable.twin`` (fitted by ``python -m decap_diff.sim.sysid``).
Limits: the policy's action and the reference are held over the horizon (no closed loop).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from decap_diff.conf.schema import LearnableUpdateCfg

MAX_HORIZON_S = 0.2
"""Longest differentiable horizon [s]: past it the tape's gradients of contact-rich standing drift from finite
differences (30-45 % at 0.5 s, ``python -m decap_diff.sim.diff --check``)."""

SNR_WINDOW = 10
"""Updates over which the gradient's signal-to-noise ratio |mean| / std is logged (``Learnable/grad_snr_g<g>``)."""


class ScheduleUpdater:
    """Computes dL/dw on the training state and updates a learnable schedule.

    Args:
        env: The torque-stage ``LeggedEnv`` (decap_torque mode, with a reference).
        cfg: Worlds, horizon and time step of the differentiable rollout.
        seed: Seed of the world sampling.
    """

    def __init__(self, env, cfg: LearnableUpdateCfg, seed: int = 0) -> None:
        from decap_diff.sim.diff import DiffCfg, DiffRollout

        if not 0 < cfg.horizon_s <= MAX_HORIZON_S:
            raise ValueError(f"train.learnable.horizon_s={cfg.horizon_s}: must lie in (0, {MAX_HORIZON_S}] s (longer "
                             "differentiable rollouts through contact give gradients that finite differences do not "
                             "confirm)")
        from decap_diff.sim.sysid import training_step_figures

        self.env = env
        self.cfg = cfg
        group_count = env.schedule.group_count
        twin = dataclasses.asdict(cfg.twin)
        step = training_step_figures(env.sim_cfg, cfg.dt) if twin.pop("match_training_step") else {
            "min_armature": env.sim_cfg.min_armature}
        every = step.get("loss_every", 1)
        steps = max(1, int(round(cfg.horizon_s / cfg.dt / every))) * every
        control_substeps = max(1, int(round(env.sim_cfg.control_dt / cfg.dt)))
        self.rollout = DiffRollout(
            env.spec,
            DiffCfg(device=str(env.model.device), world_count=cfg.worlds, dt=cfg.dt, steps=steps,
                    control_substeps=control_substeps, **twin, **step),
            joint_group=env.joint_groups(group_count) if group_count > 1 else None,
        )
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self._history: list[np.ndarray] = []  # the last SNR_WINDOW relative gradients

    def update(self, actor, schedule) -> dict[str, float]:
        """One schedule update from the current policy; returns scalars for TensorBoard."""
        env = self.env
        t0 = time.perf_counter()
        worlds = torch.randperm(env.num_envs, generator=self.generator)[: self.cfg.worlds].to(env.torch_device)
        with torch.inference_mode():
            action = actor(env.get_observations())[worlds]
            tau = torch.clamp(action, -env.cfg.action_clip, env.cfg.action_clip) * env.cfg.torque_action_scale
            q_ref = env.reference_at(env.ref_q)[worlds]
            joint_q, joint_qd = env.joint_q[worlds], env.joint_qd[worlds]
        weight = schedule.weight(env.global_step)
        weights = weight.detach().cpu().numpy() if isinstance(weight, torch.Tensor) else np.array([weight])
        loss, grads = self.rollout.loss_and_grad(joint_q, joint_qd, q_ref, tau, weights, wrt=("weight",))
        prior_free = self.rollout.loss(joint_q, joint_qd, q_ref, tau, np.zeros_like(weights))
        relative = np.atleast_1d(grads["weight"]) / max(prior_free, 1e-12)
        schedule.update_from_gradient(env.global_step, relative if weights.size > 1 else float(relative[0]))
        self._history = (self._history + [relative])[-SNR_WINDOW:]
        out = {"Learnable/loss": loss, "Learnable/loss_prior_free": prior_free,
               "Learnable/update_s": time.perf_counter() - t0}
        history = np.array(self._history)
        for g, value in enumerate(np.atleast_1d(grads["weight"])):
            out[f"Learnable/dL_dw_g{g}"] = float(value)
            out[f"Learnable/dLrel_dw_g{g}"] = float(relative[g])
            if len(history) > 1:
                out[f"Learnable/grad_snr_g{g}"] = float(abs(history[:, g].mean()) / max(history[:, g].std(), 1e-12))
        return out
