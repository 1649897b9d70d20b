"""Deployable policies for the Drake verification: a decap_diff bundle or a foreign network plus a sidecar.

:class:`DeployPolicy` is the one interface the controllers and the report use, whatever the policy's origin:

- a decap_diff bundle (``policy.pt``, :func:`decap_diff.policies.bundle.load_bundle`), or
- a foreign MLP, TorchScript (``.pt``/``.ts``/``.jit``) or ONNX (``.onnx``, run with onnxruntime), described by a
  YAML or JSON sidecar (:func:`load_sidecar_policy`).

Sidecar (YAML or JSON; the names and meanings of a bundle's fields)::

    robot: go1                                   # a decap_diff.robots name
    joint_names: [FR_hip_joint, ...]             # action order
    default_joint_pos: [0.1, 0.8, -1.5, ...]     # [rad], list in action order or {joint: value}
    control_dt: 0.02                             # [s]
    obs_layout:                                  # ordered terms, see OBS_TERMS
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

Every check runs at load (:func:`load_policy`), before anything is simulated, and failures raise
:class:`decap_diff.policies.bundle.BundleError` (file, field and what was expected) or :class:`PolicyError` (the
policy does not fit the robot: unknown robot, joint names, observation terms, network input/output sizes).

Imports torch, numpy and decap_diff.policies/robots only (onnxruntime and yaml inside the loaders).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from decap_diff.commands import training_command_range
from decap_diff.policies.bundle import (
    ActionType,
    BundleError,
    Gains,
    ObsTerm,
    PolicyBundle,
    build_observation,
    load_bundle,
)
from decap_diff.robots import get_spec
from decap_diff.robots.spec import RobotSpec

OBS_TERMS: dict[str, str] = {
    "projected_gravity": "3: gravity unit vector in the base frame",
    "base_lin_vel": "3: base linear velocity in the base frame [m/s]",
    "base_ang_vel": "3: base angular velocity in the base frame [rad/s]",
    "commands": "3: commanded (v_x [m/s], v_y [m/s], omega_z [rad/s]) in the base frame",
    "joint_pos_rel": "J: joint positions minus the default pose [rad], action order",
    "joint_vel": "J: joint velocities [rad/s], action order",
    "last_action": "J: the network's previous raw output a (after action_clip)",
}
"""Observation terms the Drake rollout can build: name -> dim and meaning (J = joint count)."""

_JOINT_SIZED_TERMS = ("joint_pos_rel", "joint_vel", "last_action")

FOREIGN_SUFFIXES = {".onnx": "onnx", ".pt": "torchscript", ".ts": "torchscript", ".jit": "torchscript",
                    ".torchscript": "torchscript"}
"""File suffixes of foreign networks and their runtimes."""


class PolicyError(ValueError):
    """A policy does not fit the robot or the verification (names the file and the problem)."""


@dataclass
class DeployNetwork:
    """One network of a deployable policy.

    Attributes:
        name: ``"torque"`` or ``"position"``.
        action_type: How the raw output becomes a command.
        action_scale: Scale of the raw output, shape (J,).
        pd_gains: Position networks: the PD gains they were trained with; ``None`` for torque networks.
        forward: Raw action a, shape (J,), of an observation, shape (obs_dim,) (float64 in, float64 out).
        runtime: ``"torch"``, ``"torchscript"`` or ``"onnx"``.
    """

    name: str
    action_type: ActionType
    action_scale: np.ndarray
    pd_gains: Gains | None
    forward: Callable[[np.ndarray], np.ndarray]
    runtime: str


@dataclass
class DeployPolicy:
    """A controller's networks and their interface, as a bundle describes them (see the module docstring).

    Attributes:
        source: The file it came from (used in messages).
        origin: ``"bundle"`` or ``"foreign"``.
        robot: Robot name.
        joint_names: Actuated joints in action order (J of them).
        default_joint_pos: Default joint positions [rad], shape (J,).
        control_dt: Policy period [s].
        obs_layout: Ordered observation terms.
        obs_clip: Clip of the whole observation.
        action_clip: Clip of the raw outputs.
        torque_limits: Symmetric torque limits [N·m], shape (J,).
        networks: ``"torque"`` and/or ``"position"``.
        deployment_gains: Low-gain PD of the assisted controller, or ``None``.
        command_range: Largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] the policy was trained for, if known.
        min_armature: Lower bound on every actuated joint's armature (reflected rotor inertia) the policy was
            trained with [kg·m²] (a bundle's ``config.sim.min_armature``; 0: the robot's own figures). The Drake
            twin applies the same floor, so both simulators integrate the dynamics the policy was trained on.
        summary: Plain-data description for the report.
    """

    source: str
    origin: str
    robot: str
    joint_names: list[str]
    default_joint_pos: np.ndarray
    control_dt: float
    obs_layout: list[ObsTerm]
    obs_clip: float
    action_clip: float
    torque_limits: np.ndarray
    networks: dict[str, DeployNetwork]
    deployment_gains: Gains | None = None
    command_range: tuple[float, float, float] | None = None
    min_armature: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def joint_count(self) -> int:
        """Number of actuated joints J."""
        return len(self.joint_names)

    @property
    def obs_dim(self) -> int:
        """Observation dim (sum of the layout's dims)."""
        return sum(int(term.dim) for term in self.obs_layout)

    def observation(self, terms: Mapping[str, np.ndarray]) -> np.ndarray:
        """The observation vector, shape (obs_dim,), from raw terms (scaled and clipped as the layout says)."""
        return build_observation(self.obs_layout, terms, clip=self.obs_clip)

    def act(self, name: str, obs: np.ndarray) -> np.ndarray:
        """Raw output a of network ``name``, clipped to ``±action_clip``, shape (J,)."""
        return np.clip(self.networks[name].forward(obs), -self.action_clip, self.action_clip)

    def action_command(self, name: str, action: np.ndarray) -> np.ndarray:
        """Torque [N·m] (torque network) or joint target [rad] (position network) of a clipped raw action."""
        network = self.networks[name]
        command = network.action_scale * action
        if network.action_type is ActionType.POSITION:
            command = command + self.default_joint_pos
        return command


@dataclass(frozen=True)
class PolicySource:
    """Where a policy comes from (picklable, so worker processes can load it themselves).

    Attributes:
        path: Bundle, TorchScript or ONNX file.
        sidecar: YAML/JSON description of a foreign network; ``None`` for a bundle.
        trust_torchscript: Allow a TorchScript network. TorchScript is code: ``torch.jit.load`` runs the module's
            ``__setstate__`` and every call runs its ``forward``, so only a file from a trusted source may be loaded.
            ONNX is the safe way to bring a foreign network (a graph of operators, no code).
    """

    path: str
    sidecar: str | None = None
    trust_torchscript: bool = False


def load_policy(source: PolicySource | str | os.PathLike[str], sidecar: str | os.PathLike[str] | None = None,
                trust_torchscript: bool = False) -> DeployPolicy:
    """Load and check a policy for Drake: a bundle, or a foreign network with its sidecar.

    Args:
        source: A :class:`PolicySource` or the policy file.
        sidecar: The sidecar of a foreign network (ignored when ``source`` is a :class:`PolicySource`).
        trust_torchscript: Allow a TorchScript network (see :class:`PolicySource`; ignored likewise).

    Returns:
        The checked policy; its networks have been run once on a zero observation.

    Raises:
        BundleError: The file is unreadable, not a bundle, or a field is invalid.
        PolicyError: The policy does not fit its robot (unknown robot, joint names, observation terms or sizes).
    """
    if not isinstance(source, PolicySource):
        source = PolicySource(str(source), None if sidecar is None else str(sidecar), trust_torchscript)
    path = Path(source.path)
    if source.sidecar is None:
        if path.suffix.lower() == ".onnx" or (path.is_file() and _is_torchscript(path)):
            raise BundleError(f"{path}: a foreign network needs a sidecar describing it (--sidecar FILE.yaml)")
        policy = _from_bundle(load_bundle(path), str(path))
    else:
        policy = load_sidecar_policy(path, Path(source.sidecar), source.trust_torchscript)
    check_policy(policy)
    return policy


def _is_torchscript(path: Path) -> bool:
    """TorchScript archives are zip files holding ``code/`` and ``constants.pkl``."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
    return any("/code/" in name for name in names) and any(name.endswith("constants.pkl") for name in names)


def _from_bundle(bundle: PolicyBundle, source: str) -> DeployPolicy:
    joint_count = bundle.joint_count
    networks = {}
    for name, spec in bundle.networks.items():
        actor = bundle.actor(name)
        networks[name] = DeployNetwork(
            name=name,
            action_type=spec.action_type,
            action_scale=np.broadcast_to(np.asarray(spec.action_scale, dtype=float), (joint_count,)).copy(),
            pd_gains=spec.pd_gains,
            forward=_torch_forward(actor),
            runtime="torch",
        )
    summary = {
        "origin": "bundle",
        "source": source,
        "robot": bundle.robot,
        "joint_names": list(bundle.joint_names),
        "control_dt": bundle.control_dt,
        "sim_dt": bundle.sim_dt,
        "obs_layout": [term.to_dict() for term in bundle.obs_layout],
        "networks": {name: {"action_type": str(spec.action_type), "action_scale": spec.action_scale,
                            "arch": {k: v for k, v in spec.arch.items() if k != "head"},
                            "pd_gains": None if spec.pd_gains is None else spec.pd_gains.to_dict()}
                     for name, spec in bundle.networks.items()},
        "deployment_gains": None if bundle.deployment_gains is None else bundle.deployment_gains.to_dict(),
        "prior": None if bundle.prior is None else {"schedule": bundle.prior.schedule, "weight": bundle.prior.weight,
                                                    "step": bundle.prior.step},
        "min_armature": _bundle_min_armature(bundle, source),
        "git_commit": bundle.git_commit,
        "created": bundle.created,
    }
    return DeployPolicy(
        source=source,
        origin="bundle",
        robot=bundle.robot,
        joint_names=list(bundle.joint_names),
        default_joint_pos=np.asarray(bundle.default_joint_pos, dtype=float),
        control_dt=float(bundle.control_dt),
        obs_layout=list(bundle.obs_layout),
        obs_clip=float(bundle.obs_clip),
        action_clip=float(bundle.action_clip),
        torque_limits=np.asarray(bundle.torque_limits, dtype=float),
        networks=networks,
        deployment_gains=bundle.deployment_gains,
        command_range=training_command_range(bundle.config, torque="torque" in bundle.networks),
        min_armature=summary["min_armature"],
        summary=summary,
    )


def _bundle_min_armature(bundle: PolicyBundle, source: str) -> float:
    """The armature floor of the bundle's training sim (``config.sim.min_armature``) [kg·m²]; 0 when absent (bundles
    from before the floor existed were trained on the robot's own armature)."""
    sim = bundle.config.get("sim") if isinstance(bundle.config, Mapping) else None
    value = sim.get("min_armature") if isinstance(sim, Mapping) else None
    if value is None:
        return 0.0
    value = _number(value, f"{source}: config.sim.min_armature")
    if value < 0:
        raise BundleError(f"{source}: config.sim.min_armature is {value}, expected >= 0 [kg·m²]")
    return value


def _torch_forward(module: torch.nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    def forward(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            out = module(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        return np.asarray(out, dtype=np.float64).reshape(-1)

    return forward


def _onnx_forward(path: Path) -> tuple[Callable[[np.ndarray], np.ndarray], dict[str, Any]]:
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
    info = {"input": input_name, "input_shape": [d if isinstance(d, int) else str(d) for d in inputs[0].shape],
            "output": output_name}

    def forward(obs: np.ndarray) -> np.ndarray:
        (out,) = session.run([output_name], {input_name: np.asarray(obs, dtype=np.float32).reshape(1, -1)})
        return np.asarray(out, dtype=np.float64).reshape(-1)

    return forward, info


def _torchscript_forward(path: Path, trusted: bool) -> Callable[[np.ndarray], np.ndarray]:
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
    return _torch_forward(module)


def load_sidecar_policy(path: Path, sidecar: Path, trust_torchscript: bool = False) -> DeployPolicy:
    """A foreign network (TorchScript or ONNX) described by a YAML/JSON sidecar (see the module docstring).

    A TorchScript network loads only with ``trust_torchscript`` (see :class:`PolicySource`).

    Raises:
        BundleError: Unreadable files or an invalid sidecar field (named).
    """
    raw = _read_sidecar(sidecar)
    where = str(sidecar)

    def fail(message: str):
        raise BundleError(f"{where}: {message}")

    known = {"robot", "joint_names", "default_joint_pos", "control_dt", "obs_layout", "obs_clip", "action_clip",
             "torque_limits", "deployment_gains", "action", "pd_gains", "networks", "command_range", "min_armature",
             "notes"}
    unknown = sorted(set(raw) - known)
    if unknown:
        fail(f"unknown keys {unknown}; valid keys {sorted(known)}")
    for key in ("robot", "joint_names", "default_joint_pos", "control_dt", "obs_layout"):
        if key not in raw:
            fail(f"missing key {key!r}")
    robot = raw["robot"]
    if not isinstance(robot, str) or not robot:
        fail(f"robot is {robot!r}, expected a robot name")
    joint_names = raw["joint_names"]
    if not isinstance(joint_names, list) or not joint_names or not all(isinstance(n, str) for n in joint_names):
        fail(f"joint_names is {joint_names!r:.80}, expected a non-empty list of joint names")
    if len(set(joint_names)) != len(joint_names):
        fail("joint_names has duplicates")
    count = len(joint_names)
    default = raw["default_joint_pos"]
    if isinstance(default, Mapping):
        missing = [n for n in joint_names if n not in default]
        if missing or set(default) - set(joint_names):
            fail(f"default_joint_pos names {sorted(default)}, expected exactly joint_names")
        default = [default[n] for n in joint_names]
    default = _floats(default, f"{where}: default_joint_pos", count)
    control_dt = _number(raw["control_dt"], f"{where}: control_dt", positive=True)
    layout = _layout(raw["obs_layout"], where)
    obs_clip = _number(raw.get("obs_clip", math.inf), f"{where}: obs_clip", positive=True)
    action_clip = _number(raw.get("action_clip", math.inf), f"{where}: action_clip", positive=True)
    torque_limits = None
    if raw.get("torque_limits") is not None:
        torque_limits = _floats(raw["torque_limits"], f"{where}: torque_limits", count, positive=True)
    command_range = None
    if raw.get("command_range") is not None:
        command_range = tuple(_floats(raw["command_range"], f"{where}: command_range", 3, positive=True))
    min_armature = 0.0
    if raw.get("min_armature") is not None:
        min_armature = _number(raw["min_armature"], f"{where}: min_armature")
        if min_armature < 0:
            fail(f"min_armature is {min_armature}, expected >= 0 [kg·m²]")
    deployment = None
    if raw.get("deployment_gains") is not None:
        deployment = _gains(raw["deployment_gains"], f"{where}: deployment_gains", count)

    if "networks" in raw:
        if "action" in raw or "pd_gains" in raw:
            fail("give either networks or top-level action/pd_gains, not both")
        entries = raw["networks"]
        if not isinstance(entries, Mapping) or not entries:
            fail("networks must be a non-empty mapping of torque/position entries")
    else:
        if "action" not in raw:
            fail("missing key 'action' ({type: torque|position, scale: ...}) or 'networks'")
        action = raw["action"]
        kind = action.get("type") if isinstance(action, Mapping) else None
        entries = {str(kind): {"action": action, "pd_gains": raw.get("pd_gains")}}
    networks: dict[str, DeployNetwork] = {}
    files: dict[str, str] = {}
    for name, entry in entries.items():
        label = f"{where}: networks.{name}"
        valid = [str(t) for t in ActionType]
        if name not in valid:
            fail(f"network {name!r} (action.type) is unknown, expected one of {valid}")
        if not isinstance(entry, Mapping) or not isinstance(entry.get("action"), Mapping):
            raise BundleError(f"{label}: expected a mapping with action: {{type, scale}}")
        action = entry["action"]
        if action.get("type", name) != name:
            raise BundleError(f"{label}.action.type is {action.get('type')!r}, expected {name!r}")
        if "scale" not in action:
            raise BundleError(f"{label}.action: missing 'scale'")
        scale = _floats(action["scale"], f"{label}.action.scale", count, positive=True, broadcast=True)
        gains = None
        if name == ActionType.POSITION:
            if entry.get("pd_gains") is None:
                raise BundleError(f"{label}: a position network needs pd_gains (the PD it was trained with)")
            gains = _gains(entry["pd_gains"], f"{label}.pd_gains", count)
        file = Path(path) if entry.get("file") is None else (sidecar.parent / str(entry["file"]))
        files[name] = str(file)
        networks[name] = _foreign_network(name, file, scale, gains, trust_torchscript)
    summary = {
        "origin": "foreign",
        "source": str(path),
        "sidecar": str(sidecar),
        "robot": robot,
        "joint_names": list(joint_names),
        "control_dt": control_dt,
        "obs_layout": [term.to_dict() for term in layout],
        "networks": {name: {"action_type": str(net.action_type), "action_scale": net.action_scale.tolist(),
                            "runtime": net.runtime, "file": files[name],
                            "pd_gains": None if net.pd_gains is None else net.pd_gains.to_dict()}
                     for name, net in networks.items()},
        "deployment_gains": None if deployment is None else deployment.to_dict(),
        "min_armature": min_armature,
        "notes": raw.get("notes"),
    }
    if torque_limits is None:
        try:
            spec = get_spec(robot)
        except ValueError as err:
            raise PolicyError(f"{where}: {err}") from None
        effort = {j.name: j.effort for j in spec.actuated_joints}
        torque_limits = [effort.get(n, math.inf) for n in joint_names]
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
        command_range=command_range,
        min_armature=min_armature,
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
    forward = _onnx_forward(file)[0] if runtime == "onnx" else _torchscript_forward(file, trust_torchscript)
    return DeployNetwork(name=name, action_type=ActionType(name), action_scale=np.asarray(scale, dtype=float),
                         pd_gains=gains, forward=forward, runtime=runtime)


SIDECAR_MAX_BYTES = 1 << 20
"""Largest sidecar file read [bytes]: a description of a network is a few hundred bytes."""


def _read_sidecar(sidecar: Path) -> dict[str, Any]:
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        """YAML without anchors and aliases: a kilobyte of nested aliases expands to gigabytes (a 'billion laughs')."""

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(None, None, "aliases (*name) are not accepted in a sidecar",
                                                  event.start_mark)
            return super().compose_node(parent, index)

    def no_constant(name: str):
        raise ValueError(f"non-finite number {name} is not a valid sidecar value")

    if not sidecar.is_file():
        raise BundleError(f"{sidecar}: no such file (sidecar)")
    if sidecar.stat().st_size > SIDECAR_MAX_BYTES:
        raise BundleError(f"{sidecar}: {sidecar.stat().st_size} bytes; a sidecar is at most {SIDECAR_MAX_BYTES}")
    text = sidecar.read_text()
    try:
        raw = (json.loads(text, parse_constant=no_constant) if sidecar.suffix.lower() == ".json"
               else yaml.load(text, Loader=NoAliasLoader))  # noqa: S506 (a SafeLoader subclass)
    except (json.JSONDecodeError, yaml.YAMLError, ValueError) as err:
        raise BundleError(f"{sidecar}: not valid {'JSON' if sidecar.suffix.lower() == '.json' else 'YAML'} "
                          f"({' '.join(str(err).split())[:300]})") from None
    if not isinstance(raw, dict):
        raise BundleError(f"{sidecar}: top level is {type(raw).__name__}, expected a mapping (see verify/policy.py)")
    return raw


def _number(value: Any, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise BundleError(f"{where} is {value!r}, expected a number")
    if positive and not value > 0:
        raise BundleError(f"{where} is {value!r}, expected > 0")
    return float(value)


def _floats(value: Any, where: str, count: int, positive: bool = False, broadcast: bool = False) -> list[float]:
    if broadcast and isinstance(value, int | float) and not isinstance(value, bool):
        value = [value] * count
    if not isinstance(value, list | tuple) or len(value) != count:
        raise BundleError(f"{where} is {value!r:.80}, expected {count} numbers (one per joint)")
    out = [_number(v, where, positive) for v in value]
    if not all(math.isfinite(v) for v in out):
        raise BundleError(f"{where} has non-finite values")
    return out


def _gains(value: Any, where: str, count: int) -> Gains:
    if not isinstance(value, Mapping) or set(value) != {"kp", "kd"}:
        raise BundleError(f"{where} is {value!r:.80}, expected {{kp: ..., kd: ...}} (scalars or one per joint)")
    kp = _floats(value["kp"], f"{where}.kp", count, broadcast=True)
    kd = _floats(value["kd"], f"{where}.kd", count, broadcast=True)
    if any(v < 0 for v in kp + kd):
        raise BundleError(f"{where}: gains must be >= 0")
    return Gains(kp, kd)


def _layout(value: Any, where: str) -> list[ObsTerm]:
    if not isinstance(value, list) or not value:
        raise BundleError(f"{where}: obs_layout is {value!r:.80}, expected a non-empty list of terms")
    terms = []
    for i, term in enumerate(value):
        label = f"{where}: obs_layout[{i}]"
        if not isinstance(term, Mapping) or "name" not in term or "dim" not in term:
            raise BundleError(f"{label} is {term!r:.80}, expected {{name, dim, scale?, clip?}}")
        if set(term) - {"name", "dim", "scale", "clip"}:
            raise BundleError(f"{label} has unknown keys {sorted(set(term) - {'name', 'dim', 'scale', 'clip'})}")
        dim = term["dim"]
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise BundleError(f"{label}.dim is {dim!r}, expected a positive int")
        scale = term.get("scale", 1.0)
        scale = _number(scale, f"{label}.scale") if not isinstance(scale, list) else _floats(scale, f"{label}.scale",
                                                                                              dim)
        clip = term.get("clip")
        clip = None if clip is None else _number(clip, f"{label}.clip", positive=True)
        terms.append(ObsTerm(str(term["name"]), dim, scale, clip))
    return terms


def check_policy(policy: DeployPolicy) -> RobotSpec:
    """Check that a policy fits its robot and the Drake rollout; return the robot's spec.

    Checks: the robot exists; the joint names are exactly the robot's actuated joints (any order); every
    observation term is one :data:`OBS_TERMS` builds, with its dim; control_dt is positive; every network maps an
    observation of the layout's size to J finite outputs.

    Raises:
        PolicyError: Naming the file and the problem.
    """
    where = policy.source
    try:
        spec = get_spec(policy.robot)
    except ValueError as err:
        raise PolicyError(f"{where}: {err}") from None
    model = spec.joint_names
    unknown = [n for n in policy.joint_names if n not in model]
    missing = [n for n in model if n not in policy.joint_names]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"joint(s) {unknown} are not in the {spec.name} model")
        if missing:
            parts.append(f"model joint(s) {missing} are not driven by the policy")
        raise PolicyError(f"{where}: {'; '.join(parts)}; model joints: {model}")
    count = policy.joint_count
    for term in policy.obs_layout:
        if term.name not in OBS_TERMS:
            raise PolicyError(f"{where}: observation term {term.name!r} cannot be built in Drake; known terms: "
                              f"{sorted(OBS_TERMS)}")
        want = count if term.name in _JOINT_SIZED_TERMS else 3
        if term.dim != want:
            raise PolicyError(f"{where}: observation term {term.name!r} has dim {term.dim}, expected {want}")
    probe = np.zeros(policy.obs_dim)
    for name, network in policy.networks.items():
        try:
            out = _probe(network.forward, probe, PROBE_TIMEOUT_S)
        except TimeoutError:
            raise PolicyError(f"{where}: network {name!r} did not return within {PROBE_TIMEOUT_S} s on one "
                              "observation (one control step has 0.02 s); refusing to run it") from None
        except Exception as err:  # torch/onnxruntime raise assorted errors on a wrong input size
            raise PolicyError(f"{where}: network {name!r} does not accept an observation of size {policy.obs_dim} "
                              f"(the sum of obs_layout dims): {type(err).__name__}: {str(err).splitlines()[0][:200]}"
                              ) from None
        if out.shape != (count,):
            raise PolicyError(f"{where}: network {name!r} returns {out.size} values, expected {count} (joint count)")
        if not np.all(np.isfinite(out)):
            raise PolicyError(f"{where}: network {name!r} returns non-finite values on a zero observation")
    return spec


PROBE_TIMEOUT_S = 10.0
"""How long the load-time probe waits for one forward pass [s] (a policy step needs well under 0.02 s)."""


def _probe(forward: Callable[[np.ndarray], np.ndarray], obs: np.ndarray, timeout_s: float) -> np.ndarray:
    """``forward(obs)`` in a daemon thread; ``TimeoutError`` when it has not returned after ``timeout_s``.

    A network that never returns (a foreign TorchScript ``forward`` can loop forever) is left running in its daemon
    thread, which does not keep the process alive; the caller reports the error and exits.
    """
    import threading

    result: dict[str, Any] = {}

    def run() -> None:
        try:
            result["out"] = forward(obs)
        except BaseException as err:  # handed to the caller's thread, which raises it
            result["error"] = err

    thread = threading.Thread(target=run, name="policy-probe", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise TimeoutError
    if "error" in result:
        raise result["error"]
    return result["out"]


def joint_permutation(policy_joints: Sequence[str], model_joints: Sequence[str]) -> np.ndarray:
    """Index into ``model_joints`` of each policy joint, shape (J,) (names must match; see :func:`check_policy`)."""
    position = {name: i for i, name in enumerate(model_joints)}
    return np.array([position[name] for name in policy_joints], dtype=np.int64)
