"""Trainer glue of the learnable schedule: its gradient from short differentiable rollouts of the training state.

Every few PPO iterations the :class:`ScheduleUpdater` samples a few worlds of the training environment (their
joint state, their reference q̂ at their episode step, and the current torque policy's action, held over the
horizon), rolls them out through ``decap_diff.sim.diff`` (Featherstone under ``wp.Tape``, dt 0.5 ms, at most
:data:`MAX_HORIZON_S`) at the current weight and once more without the prior, and hands
``dL^/dw = (dL/dw) / L(0)``, the gradient of the tracking error relative to the prior-free one, to
:meth:`LearnableSchedule.update_from_gradient`. ``priors`` never imports ``sim``: the gradient crosses here.

The twin takes the training simulator's armature floor (``sim.min_armature``), holds its torque over one training
step and reads its figures from ``train.learnable.twin`` (fitted by ``python -m decap_diff.sim.sysid``).
The reference follows each world's episode step over the horizon, and with ``train.learnable.closed_loop`` (the
default) the actor acts at every policy step on the twin's observation (its torque an input of the tape: dL/dw
includes the policy's reaction, not its derivative w.r.t. the state), built from device tensors of the twin's state
without a host round trip; otherwise its current action is held. With ``train.learnable.gains`` the same rollout
also differentiates w.r.t. the prior's gains, and :class:`~decap_diff.priors.gains.LearnableGains` steps on their
relative gradients too.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from decap_diff.conf.schema import LearnableUpdateCfg
from decap_diff.sim.model import FREE_COORDS, FREE_DOFS
from decap_diff.sim.terms import quat_rotate_inverse

MAX_HORIZON_S = 0.2
"""Longest differentiable horizon [s]: past it the tape's gradients of contact-rich standing drift from finite
differences (30-45 % at 0.5 s, ``python -m decap_diff.sim.diff --check``)."""

TWIN_OBS = ("projected_gravity", "commands", "joint_pos_rel", "joint_vel", "last_action")
"""Observation terms the closed-loop update builds from the twin's state (no noise; commands held)."""


def projected_gravity(quaternion_xyzw: torch.Tensor) -> torch.Tensor:
    """Unit gravity (0, 0, -1) in the base frame, shape (W, 3), from the base quaternion (x, y, z, w), (W, 4): the
    env's ``projected_gravity`` observation (the same rotation, :func:`decap_diff.sim.terms.quat_rotate_inverse`)."""
    gravity = torch.zeros_like(quaternion_xyzw[:, :3])
    gravity[:, 2] = -1.0
    return quat_rotate_inverse(quaternion_xyzw, gravity)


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
        from decap_diff.sim.sysid import twin_settings

        self.env = env
        self.cfg = cfg
        group_count = env.schedule.group_count
        settings = twin_settings(cfg.twin, env.sim_cfg, cfg.dt)
        every = settings.get("loss_every", 1)
        steps = max(1, int(round(cfg.horizon_s / cfg.dt / every))) * every
        self.rollout = DiffRollout(
            env.spec,
            DiffCfg(device=str(env.model.device), world_count=cfg.worlds, dt=cfg.dt, steps=steps, graph=cfg.graph,
                    tile_gemm=cfg.tile_gemm, **settings),
            joint_group=env.joint_groups(group_count) if group_count > 1 else None,
        )
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self._history: list[np.ndarray] = []  # the last SNR_WINDOW relative gradients

    def _torque(self, action: torch.Tensor) -> torch.Tensor:
        """The policy torque [N·m] of raw actions, shape (W, J), as the env applies it."""
        env = self.env
        return torch.clamp(action, -env.cfg.action_clip, env.cfg.action_clip) * env.cfg.torque_action_scale

    def _closed_loop(self, actor, action: torch.Tensor, commands: torch.Tensor):
        """The actor as the twin's policy: its action at every policy step from the twin's observation."""
        from tensordict import TensorDict

        from decap_diff.deploy.terms import build_observation

        env = self.env
        layout = env.observation_layout()
        unsupported = [term["name"] for term in layout if term["name"] not in TWIN_OBS]
        if unsupported:
            raise ValueError(f"closed-loop learnable updates observe {list(TWIN_OBS)}; the policy also observes "
                             f"{unsupported} (set train.learnable.closed_loop=false)")
        device = env.torch_device
        default_pose = torch.as_tensor(env.spec.per_joint(env.spec.default_joint_pos), dtype=torch.float32,
                                       device=device)
        last = {"action": action.detach().float()}
        commands = commands.to(device).float()

        def policy(segment: int, joint_q: torch.Tensor, joint_qd: torch.Tensor) -> torch.Tensor:
            # The twin's state as device tensors: the observation and the actor stay on the device, no host sync.
            q, qd = joint_q.to(device), joint_qd.to(device)
            terms = {"projected_gravity": projected_gravity(q[:, 3:7]), "commands": commands,
                     "joint_pos_rel": q[:, FREE_COORDS:] - default_pose, "joint_vel": qd[:, FREE_DOFS:],
                     "last_action": last["action"]}
            obs = build_observation(layout, terms, clip=env.cfg.obs_clip)
            with torch.inference_mode():
                action = actor(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))
            last["action"] = action.detach().float()
            return self._torque(action)

        return policy

    def update(self, actor, schedule, gains=None) -> dict[str, float]:
        """One schedule update from the current policy; returns scalars for TensorBoard.

        With ``gains`` (a :class:`~decap_diff.priors.gains.LearnableGains`), the same rollout also gives dL/dKp and
        dL/dKd at the gains it holds, and they take their step too (the trainer then hands them to the env).
        """
        env = self.env
        t0 = time.perf_counter()
        worlds = torch.randperm(env.num_envs, generator=self.generator)[: self.cfg.worlds].to(env.torch_device)
        segments = self.rollout.cfg.segment_count
        with torch.inference_mode():
            action = actor(env.get_observations())[worlds]
            tau = self._torque(action)
            # the reference of every policy step of the horizon, each world at its own episode step onwards
            q_ref = torch.stack([env.reference_at(env.ref_q, lag=-s)[worlds] for s in range(segments)])
            tau = tau.expand(segments, -1, -1).clone()
            joint_q, joint_qd = env.joint_q[worlds], env.joint_qd[worlds]
            commands = env.commands[worlds].clone()
        policy = self._closed_loop(actor, action, commands) if self.cfg.closed_loop else None
        weight = schedule.weight(env.global_step)
        weights = weight.detach().cpu().numpy() if isinstance(weight, torch.Tensor) else np.array([weight])
        if gains is None:
            prior_gains = {}
        else:
            kp, kd = gains.gains()
            prior_gains = {"kp": kp.numpy(), "kd": kd.numpy()}
        loss, grads = self.rollout.loss_and_grad(joint_q, joint_qd, q_ref, tau, weights,
                                                 wrt=("weight", *prior_gains), policy=policy, **prior_gains)
        policy = self._closed_loop(actor, action, commands) if self.cfg.closed_loop else None
        prior_free = self.rollout.loss(joint_q, joint_qd, q_ref, tau, np.zeros_like(weights), policy=policy)
        scale = 1.0 / max(prior_free, 1e-12)
        relative = np.atleast_1d(grads["weight"]) * scale
        schedule.update_from_gradient(env.global_step, relative if weights.size > 1 else float(relative[0]))
        if gains is not None:
            gains.update_from_gradient(grads["kp"] * scale, grads["kd"] * scale)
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
