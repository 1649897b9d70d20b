"""The one policy model every deployment backend runs: a decap_diff bundle or a foreign network plus a sidecar.

:class:`DeployPolicy` is what the controllers, the rollout loop and the reports read, whatever the policy's origin:

- a decap_diff bundle (``policy.pt``, :func:`decap_diff.policies.bundle.load_bundle`), or
- a foreign MLP, TorchScript (``.pt``/``.ts``/``.jit``) or ONNX (``.onnx``, run with onnxruntime), described by a
  YAML or JSON sidecar (:mod:`decap_diff.deploy.sidecar`, which documents the format).

Both are read through one field validator (:mod:`decap_diff.policies.bundle.validate`), and :func:`load_policy`
then checks the policy against its robot and the observation-term table (:func:`check_policy`) before anything is
simulated: failures raise :class:`~decap_diff.policies.bundle.BundleError` (file, field and what was expected) or
:class:`PolicyError` (the policy does not fit its robot).

Every network maps a batch of observations, NumPy (B, obs_dim) or torch (B, obs_dim) on any device, to raw
actions of the same kind, shape (B, J); a single observation (obs_dim,) gives (J,).

Imports torch, numpy and decap_diff.{commands,deploy,policies.bundle,robots} only (onnxruntime inside the loader).
"""

from __future__ import annotations

import dataclasses
import os
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from decap_diff.commands import training_command_range
from decap_diff.deploy.terms import OBS_TERMS, ObservationInterface, ObsTerm
from decap_diff.policies.bundle import ActionType, BundleError, Gains, PolicyBundle, load_bundle
from decap_diff.robots import get_spec
from decap_diff.robots.spec import RobotSpec

Array = Any
"""A NumPy array or a torch tensor."""


class PolicyError(ValueError):
    """A policy does not fit the robot or the simulator (names the file and the problem)."""


@dataclass
class DeployNetwork:
    """One network of a deployable policy.

    Attributes:
        name: ``"torque"`` or ``"position"``.
        action_type: How the raw output becomes a command.
        action_scale: Scale of the raw output, shape (J,).
        pd_gains: Position networks: the PD gains they were trained with; ``None`` for torque networks.
        forward: Raw actions a of observations (see the module docstring: NumPy in, NumPy float64 out; torch in,
            torch out on the input's device).
        runtime: ``"torch"``, ``"torchscript"`` or ``"onnx"``.
        module: The torch module behind ``forward`` (``None`` for ONNX), so :meth:`to` can move it.
    """

    name: str
    action_type: ActionType
    action_scale: np.ndarray
    pd_gains: Gains | None
    forward: Callable[[Array], Array]
    runtime: str
    module: torch.nn.Module | None = None

    def to(self, device: torch.device | str) -> DeployNetwork:
        """This network with its torch module on ``device`` (ONNX networks run on the host whatever the device)."""
        if self.module is None:
            return self
        module = self.module.to(device)
        return dataclasses.replace(self, module=module, forward=torch_forward(module))


@dataclass
class DeployPolicy(ObservationInterface):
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
            trained with [kg·m²] (a bundle's ``config.sim.min_armature``; 0: the robot's own figures). Every backend
            applies the same floor, so both simulators integrate the dynamics the policy was trained on.
        sim_dt: The physics step it was trained with [s], if known (a bundle's; a sidecar's optional ``sim_dt``).
        sim_settings: The training run's physics settings (a bundle's ``config.sim``; empty for foreign networks).
        summary: Plain-data description for the reports.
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
    sim_dt: float | None = None
    sim_settings: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)

    def act(self, name: str, obs: Array) -> Array:
        """Raw output a of network ``name``, clipped to ``±action_clip``, shape (..., J)."""
        out = self.networks[name].forward(obs)
        if isinstance(out, torch.Tensor):
            return torch.clamp(out, -self.action_clip, self.action_clip)
        return np.clip(out, -self.action_clip, self.action_clip)

    def to(self, device: torch.device | str) -> DeployPolicy:
        """This policy with its torch networks on ``device``."""
        return dataclasses.replace(self, networks={k: n.to(device) for k, n in self.networks.items()})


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
    """Load and check a policy: a bundle, or a foreign network with its sidecar.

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
        policy = from_bundle(load_bundle(path), str(path))
    else:
        from decap_diff.deploy.sidecar import load_sidecar_policy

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


def from_bundle(bundle: PolicyBundle, source: str = "<bundle>") -> DeployPolicy:
    """The deployable form of a validated bundle (its actors rebuilt on the CPU; not checked against the robot)."""
    joint_count = bundle.joint_count
    networks = {}
    for name, spec in bundle.networks.items():
        actor = bundle.actor(name)
        networks[name] = DeployNetwork(
            name=name,
            action_type=spec.action_type,
            action_scale=np.broadcast_to(np.asarray(spec.action_scale, dtype=float), (joint_count,)).copy(),
            pd_gains=spec.pd_gains,
            forward=torch_forward(actor),
            runtime="torch",
            module=actor,
        )
    sim = bundle.config.get("sim") if isinstance(bundle.config.get("sim"), Mapping) else {}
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
        "min_armature": _bundle_min_armature(sim, source),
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
        sim_dt=float(bundle.sim_dt),
        sim_settings=dict(sim),
        summary=summary,
    )


def _bundle_min_armature(sim: Mapping[str, Any], source: str) -> float:
    """The armature floor of the bundle's training sim (``config.sim.min_armature``) [kg·m²]; 0 when absent (bundles
    from before the floor existed were trained on the robot's own armature)."""
    from decap_diff.policies.bundle.validate import Fields

    value = sim.get("min_armature")
    if value is None:
        return 0.0
    return Fields(source).number(value, "config.sim.min_armature", nonnegative=True)


def torch_forward(module: torch.nn.Module) -> Callable[[Array], Array]:
    """The batched forward of a float32 torch module (see the module docstring for the array kinds)."""
    def forward(obs: Array) -> Array:
        with torch.no_grad():
            if isinstance(obs, torch.Tensor):
                return module(obs)
            x = torch.as_tensor(obs, dtype=torch.float32)
            out = module(x.reshape(-1, x.shape[-1]))
        return np.asarray(out, dtype=np.float64).reshape(*np.shape(obs)[:-1], -1)

    return forward


def check_policy(policy: DeployPolicy) -> RobotSpec:
    """Check that a policy fits its robot and the observation-term table; return the robot's spec.

    Checks: the robot exists; the joint names are exactly the robot's actuated joints (any order); every
    observation term is one of :data:`decap_diff.deploy.terms.OBS_TERMS`, with its dim; every network maps an
    observation of the layout's size to J finite outputs. What a simulator can observe is its backend's check.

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
            raise PolicyError(f"{where}: observation term {term.name!r} is unknown; known terms: {sorted(OBS_TERMS)}")
        want = OBS_TERMS[term.name].dim(count, len(spec.feet))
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


def require_terms(policy: DeployPolicy, observable: Sequence[str], simulator: str) -> None:
    """Raise :class:`PolicyError` when the policy observes a term ``simulator`` cannot build."""
    missing = [t.name for t in policy.obs_layout if t.name not in observable]
    if missing:
        raise PolicyError(f"{policy.source}: observation term(s) {missing} cannot be built in {simulator}; it builds "
                          f"{sorted(observable)}")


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


def policy_command_range(policy: DeployPolicy, requested: Sequence[float] | None = None,
                         ) -> tuple[tuple[float, float, float], str]:
    """The command range of the seeded schedule and where it came from: ``requested`` (``--command-range``), else
    the policy's training ranges, else :data:`decap_diff.commands.DEFAULT_COMMAND_RANGE`."""
    from decap_diff.commands import DEFAULT_COMMAND_RANGE

    if requested is not None:
        return tuple(float(v) for v in requested), "--command-range"  # type: ignore[return-value]
    if policy.command_range is not None:
        return tuple(float(v) for v in policy.command_range), "the policy's training config"  # type: ignore[return-value]
    return DEFAULT_COMMAND_RANGE, "default"
