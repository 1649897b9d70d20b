"""Do gains learned through the twin track better in the training simulator? ``train.learnable.gains`` on the CPU.

    python experiments/schedules/learned_gains.py robot=go1 [--updates 30] [--json FILE]

The learnable gains (:class:`decap_diff.priors.gains.LearnableGains`, the trainer's defaults: lr 0.1, bound 2,
max_step 0.1) take ``--updates`` steps on the relative tracking error ``L(w) / L(0)`` of the robot's calibrated twin
(``train.learnable.twin``) from sysid's training states (16 worlds, seed 0, 0.1 s: a standing robot pushed by random
policy torques, tracking a random reference near the default pose), at w = 0.5 and 0.1. Then, on the held-out
states (seed 1), the same relative error with the nominal and the learned gains, in the twin and in the training
simulator (MuJoCo-Warp): a gain change that helps only the twin would show here.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

WEIGHTS = (0.5, 0.1)
HORIZON_S = 0.1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--updates", type=int, default=30, help="gradient steps per weight")
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    from decap_diff.conf.schema import LearnableUpdateCfg
    from decap_diff.priors.gains import LearnableGains
    from decap_diff.sim.diff import DiffRollout
    from decap_diff.sim.model import FREE_COORDS
    from decap_diff.sim.sysid import calibrated_twin_cfg, cpu_training_sim, emit_report, tracking_loss, training_states

    spec, sim = cpu_training_sim(args.overrides)
    twin = DiffRollout(spec, calibrated_twin_cfg(spec.name, HORIZON_S, world_count=sim.world_count))
    train, held_out = training_states(sim, 0, HORIZON_S), training_states(sim, 1, HORIZON_S)
    nominal = spec.per_joint(spec.prior_kp), spec.per_joint(spec.prior_kd)
    per_leg = spec.dof_count // len(spec.feet)
    groups = np.arange(spec.dof_count) % per_leg
    defaults = LearnableUpdateCfg()
    sim_steps = twin.cfg.steps // twin.cfg.loss_every

    def twin_relative(scenario, weight, kp, kd) -> float:
        return twin.loss(weights=weight, kp=kp, kd=kd, **scenario.inputs()) / twin.loss(weights=0.0,
                                                                                        **scenario.inputs())

    def sim_relative(scenario, weight, kp, kd) -> float:
        def loss(w):
            sim.set_prior_gains(kp, kd)
            q = sim.rollout(scenario.joint_q, scenario.joint_qd, scenario.q_ref, scenario.tau_policy, w, sim_steps)
            return tracking_loss(q[1:, :, FREE_COORDS:], scenario.q_ref, sim.sim_cfg.decimation)

        return loss(weight) / loss(0.0)

    rows = []
    prior_free = twin.loss(weights=0.0, **train.inputs())
    for weight in WEIGHTS:
        gains = LearnableGains(*nominal, groups, lr=defaults.gain_lr, bound=defaults.gain_bound,
                               max_step=defaults.gain_max_step)
        curve = []
        for _ in range(args.updates):
            kp, kd = (g.numpy() for g in gains.gains())
            loss, grads = twin.loss_and_grad(weights=weight, kp=kp, kd=kd, wrt=("kp", "kd"), **train.inputs())
            curve.append(round(loss / prior_free, 5))
            gains.update_from_gradient(grads["kp"] / prior_free, grads["kd"] / prior_free)
        kp, kd = (g.numpy() for g in gains.gains())
        row = {"weight": weight, "train_relative_loss_by_update": curve,
               "kp_factor_by_group": np.exp(gains.theta[0].numpy()).round(4).tolist(),
               "damping_ratio_factor_by_group": np.exp(gains.theta[1].numpy()).round(4).tolist(),
               "held_out": {
                   "twin_nominal": twin_relative(held_out, weight, *nominal),
                   "twin_learned": twin_relative(held_out, weight, kp, kd),
                   "mujoco_nominal": sim_relative(held_out, weight, *nominal),
                   "mujoco_learned": sim_relative(held_out, weight, kp, kd)}}
        rows.append(row)
        h = row["held_out"]
        print(f"w {weight:g}: train L/L0 {curve[0]:.4f} -> {curve[-1]:.4f}; held-out twin {h['twin_nominal']:.4f} -> "
              f"{h['twin_learned']:.4f}, MuJoCo {h['mujoco_nominal']:.4f} -> {h['mujoco_learned']:.4f}; "
              f"Kp x {row['kp_factor_by_group']}, Kd/Kp x {row['damping_ratio_factor_by_group']}", file=sys.stderr)
    sim.set_prior_gains(*nominal)
    emit_report({"robot": spec.name, "device": "cpu", "updates": args.updates, "horizon_s": HORIZON_S,
                 "worlds": sim.world_count, "joint_groups": groups.tolist(), "rows": rows}, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
