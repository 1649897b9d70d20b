"""How far MuJoCo-Warp's own motion moves when one of its physical figures changes: the scale of a twin's error.

    python experiments/sysid/mujoco_sensitivity.py robot=go1 [--json FILE]

Rolls the training simulator (``decap_diff.sim.sysid.TrainingSimRollout``, 16 worlds, the held-out states of seed 1,
0.1 s, the DecAP law at each of w = 1, 0.1, 0.02) as it stands and with one figure of its MuJoCo model changed at a
time (contact time constant, damping ratio and impedance, friction coefficient, armature, joint friction and damping),
and reports the joint RMSE of each variant against the unchanged rollout: how much of the twin's remaining error
(``experiments/sysid/README.md``) lies within changes of that size to MuJoCo's own contact and joint figures.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

WEIGHTS = (1.0, 0.1, 0.02)


def _variants(m) -> list[tuple[str, str, object]]:
    """(name, MuJoCo model field, function of its current values giving the changed ones)."""

    def column(index: int, value: float, scale: bool = False):
        def change(a: np.ndarray) -> np.ndarray:
            a = a.copy()
            a[..., index] = a[..., index] * value if scale else value
            return a
        return change

    def joints(value: float, scale: bool = False):
        def change(a: np.ndarray) -> np.ndarray:
            a = a.copy()
            a[..., 6:] = a[..., 6:] * value if scale else value  # the free base's six dofs stay
            return a
        return change

    def impedance(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a[..., 0:2] = 0.99
        return a

    return [
        ("contact time constant 0.01 s (0.02)", "geom_solref", column(0, 0.01)),
        ("contact time constant 0.04 s (0.02)", "geom_solref", column(0, 0.04)),
        ("contact damping ratio 2 (1)", "geom_solref", column(1, 2.0)),
        ("contact impedance 0.99 (0.9-0.95)", "geom_solimp", impedance),
        ("contact friction x0.7", "geom_friction", column(0, 0.7, scale=True)),
        ("joint armature x1.19", "dof_armature", joints(1.19, scale=True)),
        ("joint friction 0", "dof_frictionloss", joints(0.0)),
        ("joint damping 0", "dof_damping", joints(0.0)),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    from decap_diff.sim.model import FREE_COORDS
    from decap_diff.sim.sysid import cpu_training_sim, emit_report, training_states

    spec, sim = cpu_training_sim(args.overrides)
    s = training_states(sim, 1, 0.1)  # the held-out states of decap_diff.sim.sysid
    steps = round(0.1 / sim.dt)
    model = sim.env.solver.mjw_model

    def joints(weight: float) -> np.ndarray:
        return sim.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, weight, steps)[1:, :, FREE_COORDS:]

    base = {w: joints(w) for w in WEIGHTS}
    rows = []
    for name, field, change in _variants(model):
        array = getattr(model, field)
        old = array.numpy().copy()
        array.assign(change(old))
        try:
            rmse = {w: float(np.sqrt(np.mean((joints(w) - base[w]) ** 2))) for w in WEIGHTS}
        finally:
            array.assign(old)
        rows.append({"variant": name, "field": field, "joint_rmse_rad": {str(w): round(v, 5) for w, v in rmse.items()}})
        print(f"{name:38s} " + "  ".join(f"w {w:g}: {v:.4f}" for w, v in rmse.items()), file=sys.stderr)
    report = {"robot": spec.name, "device": "cpu", "states": {"worlds": 16, "seed": 1, "horizon_s": 0.1},
              "weights": list(WEIGHTS), "rows": rows}
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
