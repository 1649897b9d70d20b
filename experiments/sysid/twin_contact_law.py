"""Where the twin and MuJoCo-Warp part: in the air, and on the ground with MuJoCo's contact in its penalty limit.

    python experiments/sysid/twin_contact_law.py robot=go1 [--penalty-start FILE] [--refit N] [--json FILE]

Both at 0.5 ms (MuJoCo-Warp with the DecAP torque held over each 5 ms training step, the twin without the half-step
lead, which only matters against MuJoCo's 5 ms step), from the held-out states of ``decap_diff.sim.sysid`` (16
worlds, seed 1, 0.1 s, w = 1, 0.1, 0.02):

1. **In the air**: the states lifted 0.5 m, joint friction and damping off in both, the spec's armature. Joint RMSE
   over all worlds and over the worlds whose joints stay inside their limits (Newton's penalty limit and MuJoCo's
   soft limit constraint differ, see ``experiments/sysid/README.md``).
2. **On the ground, MuJoCo in its penalty limit**: MuJoCo's contact at impedance 0.1 with its spring and damper
   matched to training's (``mujoco_added_mass.matched_solref``: the added mass 0.11/w instead of 19/w), against
   the ``"pyramid"`` twin with MuJoCo's own figures (``TrainingSimRollout.pyramid_contact_figures`` at that
   impedance, which are training's at full impedance) and against the ``"penalty"`` twin of ``--penalty-start`` (a
   sysid report; default the committed penalty fit), before and, with ``--refit N``, after N evaluations of its
   figures fitted to this MuJoCo.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from mujoco_added_mass import matched_solref

WEIGHTS = (1.0, 0.1, 0.02)
HERE = Path(__file__).parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--penalty-start", default="", help="sysid report of the penalty twin "
                        "(default: results/<robot>_cpu_penalty.json)")
    parser.add_argument("--refit", type=int, default=0, help="refit the penalty twin to MuJoCo's penalty limit")
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    from decap_diff.sim.diff import DiffRollout
    from decap_diff.sim.model import FREE_COORDS
    from decap_diff.sim.sysid import (
        FITTED,
        Comparison,
        calibrated_twin_cfg,
        cpu_training_sim,
        emit_report,
        fit,
        training_states,
    )

    spec, training = cpu_training_sim(args.overrides)
    fine = training.finer(training.dt / 10)
    ratio = fine.torque_hold

    class FineSim:
        """The fine MuJoCo-Warp as a Comparison sees a training simulator: its states after each 5 ms."""
        dt, world_count, sim_cfg = training.dt, training.world_count, training.sim_cfg

        def rollout(self, joint_q, joint_qd, q_ref, tau_policy, weight, steps):
            return fine.rollout(joint_q, joint_qd, q_ref, tau_policy, weight, steps * ratio)[::ratio]

    scenario = training_states(training, 1, 0.1)
    base = dataclasses.replace(calibrated_twin_cfg(spec.name, 0.1, world_count=16), position_lead=0.0,
                               armature_scale=1.0)
    joints = spec.actuated_joints
    spec_joints = {"joint_damping": float(np.mean([j.damping for j in joints])),
                   "joint_friction": float(np.mean([j.friction for j in joints])), "friction_velocity": 0.02}
    model = fine.env.solver.mjw_model

    # 1. in the air
    lifted = np.array(scenario.joint_q, dtype=np.float64)
    lifted[:, 2] += 0.5
    air = dataclasses.replace(scenario, joint_q=lifted)
    saved = {name: getattr(model, name).numpy().copy() for name in ("dof_frictionloss", "dof_damping")}
    for name, values in saved.items():
        changed = values.copy()
        changed[..., 6:] = 0.0
        getattr(model, name).assign(changed)
    twin = DiffRollout(spec, dataclasses.replace(base, joint_friction=0.0, joint_damping=0.0))
    lower, upper = (a.numpy().reshape(16, -1)[0, 6:] for a in (twin.model.joint_limit_lower,
                                                               twin.model.joint_limit_upper))
    in_air = {}
    for w in WEIGHTS:
        s = air
        mujoco = fine.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, w, 20 * ratio)[::ratio, :, FREE_COORDS:]
        twin.loss(weights=w, **s.inputs())
        error = twin.joint_angle_trajectory(twin.cfg.loss_every) - mujoco
        limited = np.any((mujoco < lower) | (mujoco > upper), axis=(0, 2))
        in_air[str(w)] = {"joint_rmse_rad": float(np.sqrt(np.mean(error ** 2))),
                          "worlds_past_a_limit": np.nonzero(limited)[0].tolist(),
                          "joint_rmse_within_limits_rad": float(np.sqrt(np.mean(error[:, ~limited] ** 2)))}
        print(f"air w {w}: {in_air[str(w)]}", file=sys.stderr)
    for name, values in saved.items():
        getattr(model, name).assign(values)

    # 2. MuJoCo in its penalty limit
    solref, solimp = model.geom_solref.numpy().copy(), model.geom_solimp.numpy().copy()
    impedance = 0.1
    changed_ref, changed_imp = solref.copy(), solimp.copy()
    changed_ref[..., 0:2] = matched_solref(impedance)
    changed_imp[..., 0:2] = impedance
    model.geom_solref.assign(changed_ref)
    model.geom_solimp.assign(changed_imp)
    figures = fine.pyramid_contact_figures()
    figures["contact_impedance"] = None  # constant impedance: no ramp
    pyramid = DiffRollout(spec, dataclasses.replace(base, contact_law="pyramid", **figures, **spec_joints))
    comparison = Comparison(pyramid, FineSim(), scenario)
    ground = {"pyramid_figures": figures,
              "pyramid": {str(w): comparison.joint_rmse(w) for w in WEIGHTS}}
    print(f"ground, pyramid twin with MuJoCo's figures: {ground['pyramid']}", file=sys.stderr)

    path = Path(args.penalty_start or HERE / "results" / f"{spec.name}_cpu_penalty.json")
    start = {k: v for k, v in json.loads(path.read_text())["after"]["figures"].items() if k in FITTED}
    penalty = DiffRollout(spec, dataclasses.replace(base, contact_law="penalty", contact_impedance=None, **start))
    comparison = Comparison(penalty, FineSim(), scenario)
    ground["penalty_figures"] = {"start": str(path), **start}
    ground["penalty"] = {str(w): comparison.joint_rmse(w) for w in WEIGHTS}
    print(f"ground, penalty twin ({path.name}): {ground['penalty']}", file=sys.stderr)
    if args.refit:
        fit_set = Comparison(penalty, FineSim(), training_states(training, 0, 0.1))

        def objective(values: dict[str, float]) -> float:
            penalty.set_figures(**values)
            return float(np.mean([fit_set.joint_rmse(w) for w in WEIGHTS]))

        fitted, history = fit(objective, start, step=1 / 16, max_evaluations=args.refit)
        penalty.set_figures(**fitted)
        ground["penalty_refitted"] = {"figures": fitted, "evaluations": len(history),
                                      "joint_rmse_rad": {str(w): comparison.joint_rmse(w) for w in WEIGHTS}}
        print(f"ground, penalty twin refitted: {ground['penalty_refitted']['joint_rmse_rad']}", file=sys.stderr)
    model.geom_solref.assign(solref)
    model.geom_solimp.assign(solimp)

    report = {"robot": spec.name, "device": "cpu", "dt": fine.dt, "torque_hold_s": training.dt,
              "states": {"worlds": 16, "seed": 1, "horizon_s": 0.1}, "weights": list(WEIGHTS),
              "in_the_air": in_air, "mujoco_penalty_limit": {"impedance": impedance,
                                                             "solref": list(matched_solref(impedance))},
              "on_the_ground": ground}
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
