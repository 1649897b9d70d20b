"""How much of its joint friction MuJoCo-Warp applies in motion, from sysid's held-out states at a weak prior.

    python experiments/sysid/mujoco_friction_force.py robot=go1 [--weight 0.02]

Rolls the training simulator (``decap_diff.sim.sysid.TrainingSimRollout``, 16 worlds, the held-out states of seed 1)
for 0.1 s under the DecAP law at ``--weight`` and reads, after every step, the force and velocity of each
frictionloss constraint row (``efc.type == FRICTION_DOF``); prints the mean |force| per band of |joint speed|,
against the spec's nominal joint friction.
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--weight", type=float, default=0.02, help="prior weight")
    args = parser.parse_args(argv)

    from mujoco_warp._src.types import ConstraintType

    from decap_diff.sim.sysid import cpu_training_sim, training_states

    spec, sim = cpu_training_sim(args.overrides)
    s = training_states(sim, 1, 0.1)
    efc = sim.env.solver.mjw_data.efc
    forces, speeds = [], []

    def record() -> None:
        rows = efc.type.numpy().reshape(-1) == int(ConstraintType.FRICTION_DOF)
        forces.append(efc.force.numpy().reshape(-1)[rows])
        speeds.append(efc.vel.numpy().reshape(-1)[rows])

    sim.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, args.weight, round(0.1 / sim.dt), after_step=record)
    force, speed = np.abs(np.concatenate(forces)), np.abs(np.concatenate(speeds))
    nominal = np.mean([j.friction for j in spec.actuated_joints])
    print(f"{spec.name}, w {args.weight:g}: {force.size} friction rows, nominal {nominal:g} N·m")
    for low, high in ((0, 0.05), (0.05, 0.2), (0.2, 0.5), (0.5, 1), (1, 2), (2, 5), (5, np.inf)):
        band = (speed >= low) & (speed < high)
        if band.any():
            print(f"  |qd| {low:g}-{high:g} rad/s: {band.sum():5d} rows, mean |force| {force[band].mean():.3f} N·m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
