"""Drake sim-to-sim report of a policy: ``python verify/drake_rollout.py POLICY [options]``.

Runs every requested controller (``position``, ``torque``, ``assisted``) of a policy bundle, or of a foreign
TorchScript/ONNX network described by ``--sidecar``, on flat (level 0) and seeded rough ground (levels >= 1) for
``--seeds`` seeds each, in ``--jobs`` processes, and writes ``report.json``, ``report.md``, ``fall_rate.png`` and
``attitude.png`` into ``--out`` (optionally a rerun recording of one rollout). Bad input (unknown robot, joint names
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


def _levels(text: str) -> list[int]:
    try:
        levels = [int(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"levels must be comma-separated integers, got {text!r}") from None
    if not levels or any(level < 0 for level in levels):
        raise argparse.ArgumentTypeError(f"levels must be integers >= 0, got {text!r}")
    return sorted(dict.fromkeys(levels))


def _commands(text: str) -> tuple[float, float, float]:
    from decap_diff.commands import parse_constant_command

    try:
        return parse_constant_command(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _command_range(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(item) for item in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"command range must be VX,VY,WZ numbers, got {text!r}") from None
    if len(values) != 3 or any(not v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"command range must be three numbers >= 0 (VX,VY,WZ), got {text!r}")
    return values  # type: ignore[return-value]


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    parser = argparse.ArgumentParser(prog="python verify/drake_rollout.py",
                                     description="Drake sim-to-sim report of a policy (see the module docstring).")
    parser.add_argument("policy", help="policy bundle (policy.pt), or a TorchScript/ONNX network with --sidecar")
    parser.add_argument("--sidecar", help="YAML/JSON description of a foreign network (see verify/policy.py)")
    parser.add_argument("--trust-torchscript", action="store_true",
                        help="allow a TorchScript network: it is code (loading runs its __setstate__, each step its "
                             "forward); ONNX loads no code and needs no such trust"),
    parser.add_argument("--out", help="report folder (default: drake_report next to the policy)")
    parser.add_argument("--duration", type=_positive(float), default=10.0, help="rollout length [s] (10)")
    parser.add_argument("--seeds", type=_positive(int), default=10, help="seeds per controller and level (10)")
    parser.add_argument("--levels", type=_levels, default=[0, 1, 2], help="roughness levels, 0 = flat (0,1,2)")
    parser.add_argument("--controllers", default=None,
                        help="comma-separated subset of position,torque,assisted (default: all the policy supports)")
    parser.add_argument("--dt", type=_positive(float), default=0.002, help="Drake physics step [s] (0.002)")
    parser.add_argument("--terrain", default="boards", help="rough terrain kind for levels >= 1: boards, steps, "
                        "heightfield (boards; heightfields build one box per column and are slow in Drake)")
    parser.add_argument("--terrain-size", type=_positive(float), default=None,
                        help="terrain side [m] (default: 2 + the distance the commands can cover)")
    parser.add_argument("--commands", type=_commands, default=None, metavar="constant:VX,VY,WZ",
                        help="hold one command for the whole rollout instead of the seeded forward, lateral, turn, "
                             "stop schedule (for policies trained at one command)")
    parser.add_argument("--command-range", type=_command_range, default=None,
                        help="largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] of the commands, e.g. 0.5,0.25,0.5 "
                        "(default: the training ranges in the bundle's config, else 0.5,0.25,0.5)")
    parser.add_argument("--max-tilt", type=_positive(float), default=1.0, help="fall at |roll| or |pitch| above "
                        "this [rad] (1.0)")
    parser.add_argument("--min-base-height", type=_positive(float), default=None,
                        help="fall at a base height below this [m] (default: where the level base's collision "
                        "shapes reach the ground)")
    parser.add_argument("--rerun", help="write a rerun recording (.rrd) of one rollout: the assisted controller "
                        "(else the first), the highest level, the first seed")
    parser.add_argument("--jobs", type=_positive(int), default=None, help="worker processes (default: cores)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors on stderr")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the report; returns the exit code (0 success, 2 bad input)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    logging.getLogger("matplotlib").setLevel(logging.WARNING)

    import torch

    torch.set_num_threads(1)
    from decap_diff.policies.bundle import BundleError
    from decap_diff.terrain import KINDS
    from verify.controllers import Controller, ControllerKind, available_controllers, parse_controllers
    from verify.policy import PolicyError, PolicySource, load_policy
    from verify.report import build_report, performance, write_report
    from verify.rollout import RolloutCfg, build_rollout_plant, rollout_terrain, run_sweep, sweep_tasks

    try:
        if args.terrain not in KINDS or args.terrain == "flat":
            raise PolicyError(f"unknown rough terrain kind {args.terrain!r}; valid: "
                              f"{', '.join(k for k in KINDS if k != 'flat')}")
        source = PolicySource(str(args.policy), None if args.sidecar is None else str(args.sidecar),
                              args.trust_torchscript)
        policy = load_policy(source)
        available = available_controllers(policy)
        if args.controllers is None:
            controllers = available
            if not controllers:
                raise PolicyError(f"{policy.source}: supports no controller (networks {sorted(policy.networks)})")
        else:
            try:
                controllers = parse_controllers(args.controllers)
            except ValueError as err:
                raise PolicyError(str(err)) from None
        if args.command_range is not None:
            command_range, range_source = args.command_range, "--command-range"
        elif policy.command_range is not None:
            command_range, range_source = policy.command_range, "the policy's training config"
        else:
            command_range, range_source = RolloutCfg.command_range, "default"
        cfg = RolloutCfg(duration=args.duration, dt=args.dt, terrain_kind=args.terrain, terrain_size=args.terrain_size,
                         command_range=tuple(command_range), max_tilt=args.max_tilt,
                         min_base_height=args.min_base_height, constant_command=args.commands)
        # Build each controller's plant once here so that a joint or gain problem stops before the sweep.
        decimation = policy.control_dt / cfg.dt
        if abs(decimation - round(decimation)) > 1e-6 or round(decimation) < 1:
            raise PolicyError(f"{policy.source}: control_dt {policy.control_dt} s is not an integer multiple of "
                              f"--dt {cfg.dt} s")
        flat = rollout_terrain(0, 0, cfg)
        for kind in controllers:
            build_rollout_plant(policy, Controller(policy, kind), flat, cfg.dt)
    except (BundleError, PolicyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    skipped = [k.value for k in ControllerKind if k not in controllers]
    if skipped and args.controllers is None:
        log.warning("skipping controller(s) %s: the policy lacks their networks or deployment gains", skipped)

    names = [c.value for c in controllers]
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
    results = run_sweep(source, tasks, cfg, jobs=jobs, policy=policy, progress=progress)
    wall = time.perf_counter() - wall

    from decap_diff.robots import get_spec

    settings = {"duration": cfg.duration, "dt": cfg.dt, "seeds": args.seeds, "levels": args.levels,
                "controllers": names, "terrain_kind": cfg.terrain_kind, "terrain_side": cfg.terrain_side(),
                "terrain_cell": cfg.terrain_cell, "command_range": list(cfg.command_range),
                "command_range_source": range_source,
                "constant_command": list(cfg.constant_command) if cfg.constant_command is not None else None,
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
