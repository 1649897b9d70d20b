"""Foreign networks: a TorchScript or ONNX file described by a YAML or JSON sidecar, loaded as a :class:`DeployPolicy`.

Sidecar (YAML or JSON; the names and meanings of a bundle's fields, read by the bundle's field validator)::

    robot: go1                                   # a decap_diff.robots name
    joint_names: [FR_hip_joint, ...]             # action order
    default_joint_pos: [0.1, 0.8, -1.5, ...]     # [rad], list in action order or {joint: value}
    control_dt: 0.02                             # [s]
    sim_dt: 0.005                                # optional [s]: physics step trained with (Newton's default if absent)
    obs_layout:                                  # ordered terms of decap_diff.deploy.terms.OBS_TERMS
      - {name: projected_gravity, dim: 3, scale: 1.0, clip: 100.0}
      - ...
    obs_clip: 100.0                              # optional, default inf
    action_clip: 100.0                           # optional, default inf
    torque_limits: [23.7, ...]                   # optional [N·m], default the robot's effort limits
    deployment_gains: {kp: 5.0, kd: 0.5}         # optional, for the assisted controller (scalars broadcast)
    command_range: [0.5, 0.25, 0.5]              # optional: largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] trained
    min_armature: 0.005                          # optional [kg·m²]: armature floor of the training sim (default 0)
    # one network (the POLICY file itself):
    action: {type: position, scale: 0.25}        # type torque | position
    pd_gains: {kp: 20.0, kd: 0.5}                # position networks: the PD they were trained with
    # or several: networks: {torque: {file: torque.onnx, action: {...}}, position: {file: ..., action: ...,
    #                        pd_gains: {...}}}   (file relative to the sidecar; omitted = the POLICY file)

A TorchScript network loads only when trusted (:class:`decap_diff.deploy.policy.PolicySource`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from decap_diff.deploy.policy import DeployNetwork, DeployPolicy, PolicyError, torch_forward
from decap_diff.documents import MAX_BYTES, DocumentError, read_document
from decap_diff.policies.bundle import ActionType, BundleError, Gains
from decap_diff.policies.bundle.validate import Fields
from decap_diff.robots import get_spec

FOREIGN_SUFFIXES = {".onnx": "onnx", ".pt": "torchscript", ".ts": "torchscript", ".jit": "torchscript",
                    ".torchscript": "torchscript"}
"""File suffixes of foreign networks and their runtimes."""

SIDECAR_MAX_BYTES = MAX_BYTES
"""Largest sidecar file read [bytes]: a description of a network is a few hundred bytes."""

REQUIRED_KEYS = ("robot", "joint_names", "default_joint_pos", "control_dt", "obs_layout")
OPTIONAL_KEYS = ("sim_dt", "obs_clip", "action_clip", "torque_limits", "deployment_gains", "action", "pd_gains",
                 "networks", "command_range", "min_armature", "notes")


def read_sidecar(sidecar: Path) -> dict[str, Any]:
    """The sidecar's top-level mapping (safe YAML/JSON reading, :func:`decap_diff.documents.read_document`).

    Raises:
        BundleError: One line naming the file: missing, too large, aliases, non-finite JSON, not a mapping.
    """
    try:
        raw = read_document(sidecar, "sidecar", SIDECAR_MAX_BYTES)
    except DocumentError as err:
        raise BundleError(str(err)) from None
    if not isinstance(raw, dict):
        raise BundleError(f"{sidecar}: top level is {type(raw).__name__}, expected a mapping (see "
                          "decap_diff/deploy/sidecar.py)")
    return raw


def load_sidecar_policy(path: Path, sidecar: Path, trust_torchscript: bool = False) -> DeployPolicy:
    """A foreign network (TorchScript or ONNX) described by a YAML/JSON sidecar (see the module docstring).

    Raises:
        BundleError: Unreadable files or an invalid sidecar field (named).
        PolicyError: An unknown robot (when the torque limits are to come from it).
    """
    raw = read_sidecar(sidecar)
    fields = Fields(str(sidecar), "sidecar")
    fields.keys(raw, "", REQUIRED_KEYS, OPTIONAL_KEYS)
    robot = fields.string(raw["robot"], "robot")
    joint_names = fields.names(raw["joint_names"], "joint_names")
    count = len(joint_names)
    default = fields.per_joint(raw["default_joint_pos"], "default_joint_pos", joint_names)
    control_dt = fields.number(raw["control_dt"], "control_dt", positive=True)
    sim_dt = None
    if raw.get("sim_dt") is not None:
        sim_dt = fields.number(raw["sim_dt"], "sim_dt", positive=True)
        ratio = control_dt / sim_dt
        if not (ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) <= 1e-6 * ratio):
            fields.fail(f"control_dt {control_dt} is {ratio:.6g} x sim_dt {sim_dt}, expected an integer multiple >= 1")
    layout = fields.layout(raw["obs_layout"], defaults=True)
    obs_clip = fields.number(raw.get("obs_clip", math.inf), "obs_clip", positive=True, allow_inf=True)
    action_clip = fields.number(raw.get("action_clip", math.inf), "action_clip", positive=True, allow_inf=True)
    torque_limits = None
    if raw.get("torque_limits") is not None:
        torque_limits = fields.floats(raw["torque_limits"], "torque_limits", count, positive=True)
    command_range = None
    if raw.get("command_range") is not None:
        command_range = tuple(fields.floats(raw["command_range"], "command_range", 3, positive=True))
    min_armature = 0.0
    if raw.get("min_armature") is not None:
        min_armature = fields.number(raw["min_armature"], "min_armature", nonnegative=True)
    deployment = None
    if raw.get("deployment_gains") is not None:
        deployment = fields.gains(raw["deployment_gains"], "deployment_gains", count, broadcast=True)

    if "networks" in raw:
        if "action" in raw or "pd_gains" in raw:
            fields.fail("give either networks or top-level action/pd_gains, not both")
        entries = raw["networks"]
        if not isinstance(entries, Mapping) or not entries:
            fields.fail("networks must be a non-empty mapping of torque/position entries")
    else:
        if "action" not in raw:
            fields.fail("missing key 'action' ({type: torque|position, scale: ...}) or 'networks'")
        action = raw["action"]
        kind = action.get("type") if isinstance(action, Mapping) else None
        entries = {str(kind): {"action": action, "pd_gains": raw.get("pd_gains")}}
    networks: dict[str, DeployNetwork] = {}
    files: dict[str, str] = {}
    valid = [str(t) for t in ActionType]
    for name, entry in entries.items():
        label = f"networks.{name}"
        if name not in valid:
            fields.fail(f"network {name!r} (action.type) is unknown, expected one of {valid}")
        fields.keys(entry, label, ("action",), ("pd_gains", "file"))
        action = entry["action"]
        fields.keys(action, f"{label}.action", ("scale",), ("type",))
        if action.get("type", name) != name:
            fields.fail(f"{label}.action.type is {action.get('type')!r}, expected {name!r}")
        scale = fields.floats(action["scale"], f"{label}.action.scale", count, positive=True, broadcast=True)
        gains = None
        if name == ActionType.POSITION:
            if entry.get("pd_gains") is None:
                fields.fail(f"{label}: a position network needs pd_gains (the PD it was trained with)")
            gains = fields.gains(entry["pd_gains"], f"{label}.pd_gains", count, broadcast=True)
        file = Path(path) if entry.get("file") is None else (sidecar.parent / str(entry["file"]))
        files[name] = str(file)
        networks[name] = _foreign_network(name, file, scale, gains, trust_torchscript)
    if torque_limits is None:
        try:
            spec = get_spec(robot)
        except ValueError as err:
            raise PolicyError(f"{sidecar}: {err}") from None
        effort = {j.name: j.effort for j in spec.actuated_joints}
        torque_limits = [effort.get(n, math.inf) for n in joint_names]
    summary = {
        "origin": "foreign",
        "source": str(path),
        "sidecar": str(sidecar),
        "robot": robot,
        "joint_names": list(joint_names),
        "control_dt": control_dt,
        "sim_dt": sim_dt,
        "obs_layout": [term.to_dict() for term in layout],
        "networks": {name: {"action_type": str(net.action_type), "action_scale": net.action_scale.tolist(),
                            "runtime": net.runtime, "file": files[name],
                            "pd_gains": None if net.pd_gains is None else net.pd_gains.to_dict()}
                     for name, net in networks.items()},
        "deployment_gains": None if deployment is None else deployment.to_dict(),
        "min_armature": min_armature,
        "notes": raw.get("notes"),
    }
    return DeployPolicy(
        source=str(path),
        origin="foreign",
        robot=robot,
        joint_names=list(joint_names),
        default_joint_pos=np.asarray(default),
        control_dt=control_dt,
        obs_layout=layout,
        obs_clip=obs_clip,
        action_clip=action_clip,
        torque_limits=np.asarray(torque_limits, dtype=float),
        networks=networks,
        deployment_gains=deployment,
        command_range=command_range,  # type: ignore[arg-type]
        min_armature=min_armature,
        sim_dt=sim_dt,
        summary=summary,
    )


def _foreign_network(name: str, file: Path, scale: list[float], gains: Gains | None,
                     trust_torchscript: bool = False) -> DeployNetwork:
    if not file.is_file():
        raise BundleError(f"{file}: no such file (network {name!r})")
    runtime = FOREIGN_SUFFIXES.get(file.suffix.lower())
    if runtime is None:
        raise BundleError(f"{file}: unknown network file type {file.suffix!r}; expected one of "
                          f"{sorted(FOREIGN_SUFFIXES)}")
    module = None
    if runtime == "onnx":
        forward = _onnx_forward(file)
    else:
        module = _torchscript_module(file, trust_torchscript)
        forward = torch_forward(module)
    return DeployNetwork(name=name, action_type=ActionType(name), action_scale=np.asarray(scale, dtype=float),
                         pd_gains=gains, forward=forward, runtime=runtime, module=module)


def _onnx_forward(path: Path) -> Callable[[Any], Any]:
    """onnxruntime on one CPU thread; torch observations go to the host and their actions back to their device."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    try:
        session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own untyped errors for corrupt files
        raise BundleError(f"{path}: not a readable ONNX model ({type(err).__name__}: {str(err)[:200]})") from err
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1:
        raise BundleError(f"{path}: ONNX model has {len(inputs)} inputs {[i.name for i in inputs]}, expected 1 "
                          "(the observation)")
    input_name, output_name = inputs[0].name, outputs[0].name

    def run(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        (out,) = session.run([output_name], {input_name: x.reshape(-1, x.shape[-1])})
        return np.asarray(out, dtype=np.float64).reshape(*x.shape[:-1], -1)

    def forward(obs: Any) -> Any:
        if isinstance(obs, torch.Tensor):
            out = run(obs.detach().to("cpu").numpy())
            return torch.as_tensor(out, dtype=obs.dtype, device=obs.device)
        return run(obs)

    return forward


def _torchscript_module(path: Path, trusted: bool) -> torch.nn.Module:
    if not trusted:
        raise BundleError(f"{path}: a TorchScript network is code (loading it runs its __setstate__, every step its "
                          "forward); pass --trust-torchscript if you trust its source, or export it to ONNX, which "
                          "loads no code")
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except (RuntimeError, ValueError, OSError) as err:
        raise BundleError(f"{path}: not a readable TorchScript module ({type(err).__name__}: {str(err)[:200]})"
                          ) from err
    module.eval()
    return module
