"""Drake sim-to-sim report of a policy: ``python verify/drake_rollout.py POLICY [options]``.

Runs every requested controller (``position``, ``torque``, ``assisted``) of a policy bundle, or of a foreign
TorchScript/ONNX network described by ``--sidecar``, on flat (level 0) and seeded rough ground (levels >= 1) for
``--seeds`` seeds each, in ``--jobs`` processes, and writes ``report.json``, ``report.md``, ``fall_rate.png`` and
``attitude.png`` into ``--out`` (optionally a rerun recording of one rollout). Each rollout runs through
:func:`decap_diff.deploy.loop.run_rollouts` (the loop of ``python -m decap_diff.play``) on the Drake backend
(:mod:`verify.rollout`), following the seeded command schedule, ``--commands constant:VX,VY,WZ`` or ``--commands FILE``
(:mod:`decap_diff.commands`). Bad input (unknown robot, joint names
that do not match the model, a wrong observation size, a corrupt or non-bundle file) stops before any simulation
with ``error: ...`` and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

log = logging.getLogger("verify.drake_rollout")


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    from decap_diff.deploy import cli

    parser = cli.parser(
        "python verify/drake_rollout.py",
        "Drake sim-to-sim report of a policy (a bundle, or a foreign ONNX/TorchScript network with --sidecar): every\n"
        "controller on flat and seeded rough ground, --seeds seeds each, through the deployment loop the Newton\n"
        "player runs; writes report.json, report.md, fall_rate.png, attitude.png into --out.",
        "  python verify/drake_rollout.py runs/go1/T/policy.pt --levels 0,1 --seeds 5 --rerun go1_drake.rrd\n"
        "  python verify/drake_rollout.py policy.pt --commands constant:0.4,0,0 --controllers torque\n"
        "  python verify/drake_rollout.py policy.onnx --sidecar policy.yaml --commands walk.yaml")
    cli.add_rollout_arguments(parser)
    parser.add_argument("--out", help="report folder (default: drake_report next to the policy)")
    parser.add_argument("--seeds", type=cli.positive(int), default=10, help="seeds per controller and level (10)")
    parser.add_argument("--levels", type=cli.levels, default=[0, 1, 2], help="roughness levels, 0 = flat (0,1,2)")
    parser.add_argument("--dt", type=cli.positive(float), default=0.002, help="Drake physics step [s] (0.002)")
    parser.add_argument("--terrain", default="boards", help="rough terrain kind for levels >= 1: boards, steps, "
                        "heightfield (boards; heightfields build one box per column and are slow in Drake)")
    parser.add_argument("--terrain-size", type=cli.positive(float), default=None,
                        help="terrain side [m] (default: 2 + the distance the commands can cover)")
    parser.add_argument("--rerun", help="write a rerun recording (.rrd) of one rollout: the assisted controller "
                        "(else the first), the highest level, the first seed")
    parser.add_argument("--jobs", type=cli.positive(int), default=None, help="worker processes (default: cores)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the report; returns the exit code (0 success, 2 bad input)."""
    from decap_diff.deploy import cli

    args = build_parser().parse_args(argv)
    cli.start(args)
    from decap_diff.deploy.controllers import ControllerKind
    from decap_diff.deploy.policy import PolicyError
    from decap_diff.policies.bundle import BundleError
    from decap_diff.terrain import KINDS
    from verify.report import build_report, performance, write_report
    from verify.rollout import prepare_sweep, run_sweep, sweep_tasks

    try:
        if args.terrain not in KINDS or args.terrain == "flat":
            raise PolicyError(f"unknown rough terrain kind {args.terrain!r}; valid: "
                              f"{', '.join(k for k in KINDS if k != 'flat')}")
        plan = prepare_sweep(args, dt=args.dt, terrain_kind=args.terrain, terrain_size=args.terrain_size)
    except (BundleError, PolicyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    policy, names, cfg = plan.policy, plan.controllers, plan.cfg
    skipped = [k.value for k in ControllerKind if k.value not in names]
    if skipped and args.controllers is None:
        log.warning("skipping controller(s) %s: the policy lacks their networks or deployment gains", skipped)

    seeds = list(range(args.seeds))
    out = Path(args.out) if args.out else Path(args.policy).resolve().parent / "drake_report"
    rerun = None
    if args.rerun:
        chosen = "assisted" if "assisted" in names else names[0]
        rerun = (chosen, max(args.levels), seeds[0], str(Path(args.rerun).resolve()))
    tasks = sweep_tasks(names, args.levels, seeds, rerun)
    jobs = args.jobs or len(os.sched_getaffinity(0))

    def progress(result, done: int, total: int) -> None:
        m = result.metrics
        status = f"fell ({m['fall_reason']}) at {m['fall_time']:.2f} s" if m["fell"] else "ok"
        log.info("[%d/%d] %-8s level %d seed %2d: %s", done, total, result.controller, result.level, result.seed,
                 status)

    log.info("%s: %d rollouts (%s x levels %s x %d seeds, %.1f s each) on %d process(es)", policy.source,
             len(tasks), ",".join(names), args.levels, len(seeds), cfg.duration, min(jobs, len(tasks)))
    wall = time.perf_counter()
    results = run_sweep(plan.source, tasks, cfg, jobs=jobs, policy=policy, progress=progress)
    wall = time.perf_counter() - wall

    from decap_diff.deploy.loop import schedule_record
    from decap_diff.robots import get_spec

    settings = {"duration": cfg.duration, "dt": cfg.dt, "seeds": args.seeds, "levels": args.levels,
                "controllers": names, "terrain_kind": cfg.terrain_kind, "terrain_side": cfg.terrain_side(),
                "terrain_cell": cfg.terrain_cell, "command_range": list(cfg.command_range),
                "command_range_source": plan.range_source,
                "constant_command": list(cfg.constant_command) if cfg.constant_command is not None else None,
                "command_file": None if cfg.command_segments is None else schedule_record(cfg.command_segments),
                "max_tilt": cfg.max_tilt, "min_base_height": cfg.base_height_threshold(get_spec(policy.robot)),
                "contact": "point, SAP", "rerun": rerun[3] if rerun else None}
    perf = performance(results, wall, min(jobs, len(tasks)))
    perf["cores"] = len(os.sched_getaffinity(0))
    report = build_report(results, policy.summary, settings, perf)
    paths = write_report(out, report)
    print(paths["md"].read_text().split("\n\n![")[0])
    print(f"\nreport: {paths['json']}  {paths['md']}  {paths['fall_rate']}  {paths['attitude']}")
    if rerun:
        print(f"rerun recording: {rerun[3]} ({rerun[0]}, level {rerun[1]}, seed {rerun[2]}; open it with: "
              f"rerun {rerun[3]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
