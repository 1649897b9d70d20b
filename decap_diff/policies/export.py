"""Exports of a bundle's networks for deployment stacks: ONNX, TorchScript and ``torch.export`` programs.

Each export maps the observation vector ``obs`` (batch, obs_dim), built with the bundle's observation layout (see
``README.md``, "Exported networks"), to the raw actions ``a`` (batch, joint_count) before scaling: a torque network's
torque is ``scale * a`` [N·m], a position network's target ``default_joint_pos + scale * a`` [rad]. Each is checked
against the bundle's torch actor on random observations before it replaces its destination (atomically).

- ``policy_<net>.onnx``: onnxruntime or any ONNX runtime; no code runs at load.
- ``policy_<net>.jit.pt``: TorchScript, what legged_gym-derived deployment stacks load with ``torch.jit.load``
  (legged_gym's ``policy_1.pt``). Loading TorchScript runs code: load only files you trust.
- ``policy_<net>.pt2``: a ``torch.export`` program (``torch.export.load(path).module()``), dynamic batch axis.

The bundle itself (``policy.pt``) is none of these: a plain dict for ``torch.load(weights_only=True)``.
Every export carries the bundle's metadata (robot, joints, observation layout, action type and scale) as JSON.
"""

from __future__ import annotations

import io
import json
import logging
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from decap_diff.atomic import atomic_write
from decap_diff.deploy.terms import as_term, plain_scale
from decap_diff.policies.bundle import FORMAT, VERSION, PolicyBundle

EXPORT_ATOL = 1e-4
"""Largest difference allowed between an export's actions and the bundle actor's."""


def metadata(bundle: PolicyBundle, name: str) -> dict[str, str]:
    """The metadata every export of network ``name`` carries (string values; lists and scales as JSON)."""
    spec = bundle.network(name)
    return {
        "format": FORMAT,
        "format_version": str(VERSION),
        "network": name,
        "robot": bundle.robot,
        "joint_names": json.dumps(list(bundle.joint_names)),
        "default_joint_pos": json.dumps([float(v) for v in bundle.default_joint_pos]),
        "obs_layout": json.dumps([as_term(term).to_dict() for term in bundle.obs_layout]),
        "obs_clip": repr(float(bundle.obs_clip)),
        "action_clip": repr(float(bundle.action_clip)),
        "action_type": str(spec.action_type),
        "action_scale": json.dumps(plain_scale(spec.action_scale)),
        "control_dt": repr(float(bundle.control_dt)),
        "git_commit": bundle.git_commit or "",
    }


def check_matches(run, actor: nn.Module, obs_dim: int, what: str, atol: float = EXPORT_ATOL) -> None:
    """Compare ``run(obs) -> numpy actions`` with the torch actor on random observations (batches of 1 and 5)."""
    generator = torch.Generator().manual_seed(0)
    for batch in (1, 5):
        obs = torch.randn(batch, obs_dim, generator=generator)
        with torch.no_grad():
            expected = actor(obs).numpy()
        error = float(np.max(np.abs(np.asarray(run(obs)) - expected)))
        if not error <= atol:
            raise RuntimeError(f"{what} export differs from the torch actor by {error:.3g} (batch {batch}), max {atol}")


def export_onnx(bundle: PolicyBundle, name: str, path: str | os.PathLike[str], opset: int = 18) -> Path:
    """Export network ``name`` as ONNX: input ``"obs"`` (batch, obs_dim), output ``"actions"`` (batch, joint_count).

    Uses the ``torch.export``-based exporter (the TorchScript one is deprecated); the batch axis is dynamic. The
    model's metadata carries :func:`metadata`. The model is checked against the torch actor with onnxruntime before
    it replaces ``path``.

    Raises:
        ValueError: For an unknown network name or an opset below 18.
        RuntimeError: If onnxruntime's output differs from the torch actor's by more than :data:`EXPORT_ATOL`.
    """
    import onnx
    import onnxruntime

    if opset < 18:
        raise ValueError(f"opset is {opset}, expected >= 18")
    actor = bundle.actor(name)
    example = torch.zeros(2, bundle.obs_dim)  # batch 2: a batch of 1 would be specialised by torch.export
    # The exporter warns once per torchvision operator it cannot register when torchvision is absent (none is used)
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        program = torch.onnx.export(actor, (example,), dynamo=True, input_names=["obs"], output_names=["actions"],
                                    dynamic_shapes={"obs": {0: torch.export.Dim("batch")}}, opset_version=opset,
                                    external_data=False, verbose=False)
    finally:
        registration.setLevel(level)
    model = program.model_proto
    onnx.helper.set_model_props(model, metadata(bundle, name))
    onnx.checker.check_model(model)
    data = model.SerializeToString()
    session = onnxruntime.InferenceSession(data, providers=["CPUExecutionProvider"])
    check_matches(lambda obs: session.run(["actions"], {"obs": obs.numpy()})[0], actor, bundle.obs_dim, "ONNX")
    with atomic_write(path) as file:
        file.write(data)
    return Path(path)


def export_torchscript(bundle: PolicyBundle, name: str, path: str | os.PathLike[str]) -> Path:
    """Export network ``name`` as TorchScript (``torch.jit.load(path)(obs) -> actions``), metadata in the archive's
    extra file ``metadata.json``; checked against the torch actor before it replaces ``path``."""
    import warnings

    actor = bundle.actor(name)
    buffer = io.BytesIO()
    with warnings.catch_warnings():  # torch deprecates TorchScript; legged_gym-derived stacks still load it
        warnings.simplefilter("ignore", FutureWarning)
        scripted = torch.jit.script(actor)
        torch.jit.save(scripted, buffer, _extra_files={"metadata.json": json.dumps(metadata(bundle, name))})
        loaded = torch.jit.load(io.BytesIO(buffer.getvalue()))
    check_matches(lambda obs: loaded(obs).detach().numpy(), actor, bundle.obs_dim, "TorchScript")
    with atomic_write(path) as file:
        file.write(buffer.getvalue())
    return Path(path)


def export_program(bundle: PolicyBundle, name: str, path: str | os.PathLike[str]) -> Path:
    """Export network ``name`` as a ``torch.export`` program with a dynamic batch axis (``.pt2``); metadata in the
    archive's extra file ``metadata.json``; checked against the torch actor before it replaces ``path``."""
    actor = bundle.actor(name)
    example = torch.zeros(2, bundle.obs_dim)
    program = torch.export.export(actor, (example,), dynamic_shapes=({0: torch.export.Dim("batch")},))
    buffer = io.BytesIO()
    torch.export.save(program, buffer, extra_files={"metadata.json": json.dumps(metadata(bundle, name))})
    loaded = torch.export.load(io.BytesIO(buffer.getvalue())).module()
    check_matches(lambda obs: loaded(obs).detach().numpy(), actor, bundle.obs_dim, "torch.export")
    with atomic_write(path) as file:
        file.write(buffer.getvalue())
    return Path(path)


EXPORTS = {"onnx": (export_onnx, ".onnx"), "torchscript": (export_torchscript, ".jit.pt"),
           "program": (export_program, ".pt2")}
"""Export kind -> (function, file suffix); files are ``policy_<network><suffix>``."""


def check_kinds(kinds) -> None:
    """Raise ValueError naming the kinds of ``kinds`` that are not in :data:`EXPORTS`, and the valid ones."""
    unknown = [kind for kind in kinds if kind not in EXPORTS]
    if unknown:
        raise ValueError(f"unknown export kind(s) {unknown}; valid: {', '.join(EXPORTS)}")


def export_files(bundle: PolicyBundle, folder: str | os.PathLike[str], kinds=tuple(EXPORTS),
                 on_error=None) -> list[Path]:
    """Every network of ``bundle`` in each export kind of ``kinds`` into ``folder`` (``policy_<network><suffix>``).

    A failed export raises, or with ``on_error(kind, network, exc)`` is handed to it and the rest still run.
    Returns the paths written.
    """
    check_kinds(kinds)
    for noisy in ("onnxscript", "onnx_ir", "torch.onnx"):  # the exporter's INFO chatter (under Hydra's logging too)
        logging.getLogger(noisy).setLevel(logging.WARNING)
    out = []
    for name in bundle.networks:
        for kind in kinds:
            function, suffix = EXPORTS[kind]
            try:
                out.append(function(bundle, name, Path(folder) / f"policy_{name}{suffix}"))
            except Exception as exc:
                if on_error is None:
                    raise
                on_error(kind, name, exc)
    return out


def build_parser():
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m decap_diff.policies.export",
        description="Write a policy bundle's networks as deployment files (policy_<network>.onnx, .jit.pt, .pt2), "
                    "each checked against the bundle's actions: for a run trained with train.exports=[] or to "
                    "re-export a bundle.")
    parser.add_argument("policy", help="policy.pt (a policy bundle)")
    parser.add_argument("--kinds", default=",".join(EXPORTS),
                        help=f"comma-separated export kinds ({','.join(EXPORTS)}, the default)")
    parser.add_argument("--out", help="folder for the files (default: the bundle's folder)")
    parser.add_argument("--robot", help="refuse a bundle for another robot")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 success, 1 an export failed its check, 2 bad input)."""
    import sys

    from decap_diff.policies.bundle import BundleError, load_bundle

    args = build_parser().parse_args(argv)
    kinds = [kind.strip() for kind in args.kinds.split(",") if kind.strip()]
    try:
        if not kinds:
            raise ValueError(f"--kinds names no export kind; valid: {', '.join(EXPORTS)}")
        check_kinds(kinds)
        bundle = load_bundle(args.policy, robot=args.robot)
        folder = Path(args.out) if args.out else Path(args.policy).resolve().parent
        folder.mkdir(parents=True, exist_ok=True)
    except (ValueError, BundleError, OSError) as err:  # OSError: --out is a file or not writable
        print(f"error: {err}", file=sys.stderr)
        return 2
    failed = []
    written = export_files(bundle, folder, kinds, on_error=lambda kind, name, exc: failed.append((kind, name, exc)))
    for path in written:
        print(path)
    for kind, name, exc in failed:
        print(f"error: {kind} export of {name} failed: {exc}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
