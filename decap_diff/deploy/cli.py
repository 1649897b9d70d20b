"""The command-line options every deployment CLI shares (``decap_diff.play``, ``verify/drake_rollout.py``,
``verify/sim2sim.py``): argparse types and one function that adds the common options."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from decap_diff.commands import CommandsOption, parse_commands


def positive(kind: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)``, which must be > 0."""
    def parse(text: str):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def non_negative_int(text: str) -> int:
    """An argparse type: an int >= 0."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def device(text: str) -> str:
    """An argparse type: a simulation device this machine has (``cpu``, ``cuda``, ``cuda:N``; empty: CUDA when
    present), kept as given. Checking a CUDA device starts Warp, without its banner; ``cpu`` and empty need no
    check (and no Warp: ``verify/`` keeps it out of its own process)."""
    if text in ("", "cpu"):
        return text
    import warp as wp

    from decap_diff.sim.model import DeviceError, resolve_device

    level, wp.config.log_level = wp.config.log_level, max(wp.config.log_level, wp.LOG_WARNING)  # Warp's banner
    try:
        resolve_device(text)
    except DeviceError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    finally:
        wp.config.log_level = level
    return text


def levels(text: str) -> list[int]:
    """An argparse type: comma-separated roughness levels >= 0, sorted, without repeats."""
    try:
        values = [int(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"levels must be comma-separated integers, got {text!r}") from None
    if not values or any(level < 0 for level in values):
        raise argparse.ArgumentTypeError(f"levels must be integers >= 0, got {text!r}")
    return sorted(dict.fromkeys(values))


def command_range(text: str) -> tuple[float, float, float]:
    """An argparse type: ``VX,VY,WZ``, three numbers >= 0."""
    try:
        values = tuple(float(item) for item in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"command range must be VX,VY,WZ numbers, got {text!r}") from None
    if len(values) != 3 or any(not v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"command range must be three numbers >= 0 (VX,VY,WZ), got {text!r}")
    return values  # type: ignore[return-value]


def commands(text: str) -> CommandsOption:
    """An argparse type: ``constant:VX,VY,WZ`` or a schedule file (:func:`decap_diff.commands.parse_commands`)."""
    try:
        return parse_commands(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def parser(prog: str, description: str, examples: str) -> argparse.ArgumentParser:
    """A deployment CLI's parser: ``description``, then ``examples`` (lines kept as written) after the options."""
    return argparse.ArgumentParser(prog=prog, description=description, epilog="examples:\n" + examples,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)


def add_rollout_arguments(parser: argparse.ArgumentParser, sidecar: bool = True) -> None:
    """The options of every deployment CLI: policy loading, controllers, duration, commands, fall thresholds."""
    parser.add_argument("policy", help="policy bundle (policy.pt), or a TorchScript/ONNX network with --sidecar")
    if sidecar:
        parser.add_argument("--sidecar", help="YAML/JSON description of a foreign network (see "
                            "decap_diff/deploy/sidecar.py)")
        parser.add_argument("--trust-torchscript", action="store_true",
                            help="allow a TorchScript network: it is code (loading runs its __setstate__, each step "
                            "its forward); ONNX loads no code and needs no such trust")
    parser.add_argument("--controllers", "--controller", dest="controllers", default=None,
                        help="comma-separated subset of position,torque,assisted (default: all the policy supports)")
    parser.add_argument("--duration", type=positive(float), default=10.0, help="rollout length [s] (10)")
    parser.add_argument("--commands", type=commands, default=CommandsOption(), metavar="constant:VX,VY,WZ|FILE",
                        help="hold one command for the whole rollout, or follow a YAML/JSON schedule of segments "
                        "(duration_s, vx, vy, wz; see decap_diff/commands.py), instead of the seeded forward, "
                        "lateral, turn, stop schedule")
    parser.add_argument("--command-range", type=command_range, default=None,
                        help="largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] of the seeded schedule, e.g. "
                        "0.5,0.25,0.5 (default: the training ranges in the bundle's config, else 0.5,0.25,0.5)")
    parser.add_argument("--max-tilt", type=positive(float), default=1.0, help="fall at |roll| or |pitch| above "
                        "this [rad] (1.0)")
    parser.add_argument("--min-base-height", type=positive(float), default=None,
                        help="fall at a base height below this [m] (default: where the level base's collision "
                        "shapes reach the ground)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors on stderr")


def start(args: argparse.Namespace) -> None:
    """What every deployment CLI does first: log at INFO (WARNING with ``-q``), one torch thread (torch's pool
    contends with the simulators' own threads: two threads cut Drake's real-time factor 4x, DESIGN.md §3)."""
    import logging

    import torch

    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    torch.set_num_threads(1)


def policy_source(args: argparse.Namespace):
    """The :class:`decap_diff.deploy.policy.PolicySource` of the options ``policy``, ``--sidecar``,
    ``--trust-torchscript``."""
    from decap_diff.deploy.policy import PolicySource

    sidecar = getattr(args, "sidecar", None)
    return PolicySource(str(args.policy), None if sidecar is None else str(sidecar),
                        bool(getattr(args, "trust_torchscript", False)))
