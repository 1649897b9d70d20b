"""Does the twin's remaining error follow MuJoCo-Warp's contact softness? Refit the twin to a stiffer or softer MuJoCo.

    python experiments/sysid/contact_softness_fit.py robot=go1 --time-constant 0.01 \
        [--impedance D] [--cone elliptic] [--twin-dt S --kf-max KF] [--evaluations N] [--json FILE]

``decap_diff.sim.sysid`` leaves the go1 twin 0.013-0.015 rad off MuJoCo-Warp at weak priors (w <= 0.1), and
``mujoco_sensitivity.py`` shows MuJoCo's own motion there moves 0.007-0.010 rad when its contact time constant is
halved or doubled. This changes the training simulator's contact time constant (``geom_solref[0]``, 0.02 s in
training; MuJoCo clamps it at two steps, 0.01 s), draws the fit and held-out states in that simulator as sysid does,
starts from the robot's calibrated twin and refits it (same search, weights 1, 0.1, 0.02), and reports the held-out
joint RMSE per weight before and after. If the penalty contact's misfit of MuJoCo's soft constraint is what remains,
the refitted twin's error falls with a stiffer MuJoCo contact and grows with a softer one. ``--impedance D`` also sets
MuJoCo's contact impedance (``geom_solimp`` d0 and d_width) to D: a soft constraint of impedance d acts on a foot of
effective mass m like a penalty plus an added mass ``m d / (1 - d)`` along the normal, which the twin lacks: if that
were the rest, the penalty would fit a lower d better (``experiments/sysid/README.md`` has the outcome: it did not,
but that d changed MuJoCo's spring and damper too; ``mujoco_added_mass.py`` holds them). The committed results ran
on the penalty twin committed then; the robot's calibrated twin is now the ``"pyramid"`` one.
``--cone elliptic`` gives MuJoCo an elliptic friction cone, isotropic like the twin's capped friction, instead of
training's four-sided pyramid.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

WEIGHTS = (1.0, 0.1, 0.02)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--time-constant", type=float, required=True, help="MuJoCo contact time constant [s]")
    parser.add_argument("--impedance", type=float, default=None,
                        help="MuJoCo contact impedance (solimp d0 = d_width; training 0.9-0.95); default unchanged")
    parser.add_argument("--cone", choices=("pyramidal", "elliptic"), default=None,
                        help="MuJoCo friction cone (training: pyramidal); default unchanged")
    parser.add_argument("--twin-dt", type=float, default=0.0005, help="the twin's physics step [s]")
    parser.add_argument("--kf-max", type=float, default=None,
                        help="upper bound of the twin's contact_kf in the refit [N·s/m] (sysid's: 700, the explicit "
                        "friction's stability limit at 0.5 ms)")
    parser.add_argument("--evaluations", type=int, default=40, help="objective evaluations of the refit")
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    import logging

    from decap_diff.sim.diff import DiffRollout
    from decap_diff.sim.sysid import (
        BOUNDS,
        Comparison,
        calibrated_twin_cfg,
        cpu_training_sim,
        emit_report,
        fit,
        training_states,
        twin_figures,
    )

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
    start_time = time.perf_counter()
    spec, sim = cpu_training_sim(args.overrides)
    training = sim.set_contact(args.time_constant, args.impedance, args.cone)
    if args.kf_max is not None:
        BOUNDS["contact_kf"] = (BOUNDS["contact_kf"][0], args.kf_max)
    twin = DiffRollout(spec, calibrated_twin_cfg(spec.name, 0.1, world_count=16, dt=args.twin_dt))
    fit_set = Comparison(twin, sim, training_states(sim, 0, 0.1))
    held_out = Comparison(twin, sim, training_states(sim, 1, 0.1))

    def rmse(comparison: Comparison) -> dict[str, float]:
        return {str(w): round(comparison.joint_rmse(w), 5) for w in WEIGHTS}

    start = twin_figures(twin.cfg)
    before = rmse(held_out)
    print(f"calibrated twin vs MuJoCo at time constant {args.time_constant:g} s, impedance {args.impedance}, cone "
          f"{args.cone}: {before}", file=sys.stderr)

    def objective(figures: dict[str, float]) -> float:
        twin.set_figures(**figures)
        return float(np.mean([fit_set.joint_rmse(w) for w in WEIGHTS]))

    fitted, history = fit(objective, start, step=1 / 16, max_evaluations=args.evaluations)
    twin.set_figures(**fitted)
    after = rmse(held_out)
    print(f"refitted: {after}", file=sys.stderr)
    report = {"robot": spec.name, "device": "cpu", "mujoco_time_constant_s": args.time_constant,
              "training_time_constant_s": training["time_constant"],
              "mujoco_impedance": args.impedance, "training_impedance": training["impedance"],
              "mujoco_cone": args.cone or training["cone"], "training_cone": training["cone"],
              "twin_dt": args.twin_dt, "kf_bound": BOUNDS["contact_kf"],
              "states": {"worlds": 16, "fit_seed": 0, "held_out_seed": 1, "horizon_s": 0.1},
              "weights": list(WEIGHTS), "calibrated": {"figures": start, "held_out_joint_rmse_rad": before},
              "refitted": {"figures": fitted, "held_out_joint_rmse_rad": after, "evaluations": len(history)},
              "wall_s": time.perf_counter() - start_time}
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
