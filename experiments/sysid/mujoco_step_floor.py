"""How far MuJoCo-Warp's own 5 ms step lies from its converged motion: a floor for any twin that integrates finely.

    python experiments/sysid/mujoco_step_floor.py robot=go1 [--fine-dt 0.0005] [--json FILE] \
        [--time-constant S] [--impedance D]

The twin (``decap_diff.sim.sysid``) steps at 0.5 ms and is compared with MuJoCo-Warp at the training step (5 ms).
This rolls MuJoCo-Warp itself from the held-out states of that comparison (16 worlds, seed 1, 0.1 s) at 5 ms and at
``--fine-dt``, with the DecAP torque held over each 5 ms as the twin holds it, and reports the joint RMSE between
the two at the 5 ms instants, per prior weight and per 10 ms, as they stand and with the fine motion read half a
training step ahead as the twin reads its own (``DiffCfg.position_lead``): the part of the twin's error that is
MuJoCo's time discretisation rather than a difference of models.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--fine-dt", type=float, default=0.0005, help="MuJoCo-Warp's fine step [s]")
    parser.add_argument("--worlds", type=int, default=16)
    parser.add_argument("--time-constant", type=float, default=None,
                        help="MuJoCo contact time constant [s] (geom_solref[0]; training: 0.02); default unchanged")
    parser.add_argument("--impedance", type=float, default=None,
                        help="MuJoCo contact impedance (solimp d0 = d_width; training 0.9-0.95); default unchanged")
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    from decap_diff.sim.model import FREE_COORDS, FREE_DOFS
    from decap_diff.sim.sysid import WEIGHTS, cpu_training_sim, emit_report, training_states

    spec, coarse = cpu_training_sim(args.overrides, args.worlds)
    coarse_cfg = coarse.sim_cfg
    try:
        fine = coarse.finer(args.fine_dt)
    except ValueError as error:
        parser.error(f"--fine-dt: {error}")
    ratio = fine.torque_hold
    for rollout in (coarse, fine):  # the contact settings of experiments/sysid/contact_softness_fit.py
        rollout.set_contact(args.time_constant, args.impedance)
    scenario = training_states(coarse, 1, 0.1)  # the held-out states of decap_diff.sim.sysid
    steps = round(0.1 / coarse_cfg.dt)
    rows = []
    for weight in WEIGHTS:
        s = scenario
        a = coarse.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, weight, steps)[1:, :, FREE_COORDS:]
        q = fine.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, weight, steps * ratio)[:, :, FREE_COORDS:]
        b = q[ratio::ratio]
        # the twin reads its angles ahead by half a training step (DiffCfg.position_lead) to match semi-implicit
        # Euler's lead; the same reading of the fine motion (velocities by central differences) is what it aims at
        qd = np.gradient(q, args.fine_dt, axis=0)
        led = b + 0.5 * coarse_cfg.dt * (qd[ratio::ratio] - np.asarray(s.joint_qd)[None, :, FREE_DOFS:])
        per_step = np.sqrt(np.mean((a - b) ** 2, axis=(1, 2)))
        rows.append({"weight": weight, "joint_rmse_rad": float(np.sqrt(np.mean((a - b) ** 2))),
                     "joint_rmse_with_lead_rad": float(np.sqrt(np.mean((a - led) ** 2))),
                     "rmse_per_10ms_rad": [round(float(e), 5) for e in per_step[1::2]]})
        print(f"w {weight:4.2f}: MuJoCo-Warp {coarse_cfg.dt * 1e3:g} ms vs {args.fine_dt * 1e3:g} ms joint RMSE "
              f"{rows[-1]['joint_rmse_rad']:.4f} rad, with the half-step lead "
              f"{rows[-1]['joint_rmse_with_lead_rad']:.4f}", file=sys.stderr)
    report = {"robot": spec.name, "device": "cpu", "training_dt": coarse_cfg.dt, "fine_dt": args.fine_dt,
              "contact_time_constant": args.time_constant, "contact_impedance": args.impedance,
              "torque_hold_s": coarse_cfg.dt, "states": {"worlds": args.worlds, "seed": 1, "horizon_s": 0.1},
              "rows": rows}
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
