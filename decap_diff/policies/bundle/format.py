"""The policy bundle (``policy.pt``): one file that carries a trained controller from training to deployment.

A bundle is a plain dict written with ``torch.save`` and read with ``torch.load(path, weights_only=True)``: only
dicts, lists, tuples, str, int, float, bool, None and tensors, so loading a downloaded bundle cannot run code.
:func:`load_bundle` validates all of it and names what is wrong; :func:`save_bundle` runs the same validation
before writing, so an invalid bundle is never written.

This module imports only torch, numpy and the standard library: the Drake verification loads bundles without Warp,
Newton or rsl_rl. Exports of the networks (ONNX, TorchScript, ``torch.export``) live in
:mod:`decap_diff.policies.export`.

Saved layout (``FORMAT``, ``VERSION`` 1), see :meth:`PolicyBundle.to_dict`::

    format            str    "decap_diff.policy_bundle"
    version           int    1
    robot             str    robot name, e.g. "go1"
    joint_names       list[str]     actuated joints in action order (J of them)
    default_joint_pos list[float]   default joint positions [rad], length J
    control_dt        float  policy period [s]
    sim_dt            float  physics step [s]; control_dt is an integer multiple of it
    obs_layout        list[dict]    ordered terms {"name": str, "dim": int, "scale": float | list[float],
                                    "clip": float | None}; observation = concat(clip(term * scale))
    obs_clip          float  clip of the whole observation vector (may be inf)
    action_clip       float  clip of the raw policy output a before scaling (may be inf)
    torque_limits     list[float]   symmetric torque limits [N·m], length J
    networks          dict[str, dict]  "torque" and/or "position", each
                          {"arch": dict (see networks.py), "state_dict": dict[str, Tensor],
                           "action": {"type": "torque" | "position", "scale": float | list[float]},
                           "pd_gains": {"kp": list[float], "kd": list[float]} | None}
                      torque:   tau = scale * a [N·m]; pd_gains None
                      position: q* = default_joint_pos + scale * a [rad]; pd_gains = the PD gains it was trained
                                with (kp [N·m/rad], kd [N·m·s/rad])
    deployment_gains  {"kp": list[float], "kd": list[float]} | None   low-gain PD on the position policy's targets
                      added to the torque policy in the position-assisted controller
    prior             {"schedule": str, "weight": float, "step": int | None, "kp": list[float], "kd": list[float],
                       "schedule_state": dict} | None   the decaying prior at export
    config            dict   resolved training config (plain data)
    git_commit        str | None
    created           str    ISO 8601 UTC timestamp
"""

from __future__ import annotations

import math
import os
import pickle
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import torch

from decap_diff.atomic import atomic_write
from decap_diff.policies.networks import Actor, build_actor, check_arch

FORMAT = "decap_diff.policy_bundle"
"""Format tag stored under ``"format"``."""

VERSION = 1
"""Format version this code writes and reads."""

NETWORK_NAMES = ("torque", "position")
"""Valid network names in ``networks``."""


class BundleError(ValueError):
    """A policy bundle is unreadable or invalid; the message names the file, the field and what was expected."""


class ActionType(StrEnum):
    """How a network's raw output ``a`` becomes a joint command."""

    TORQUE = "torque"
    """Joint torque ``scale * a`` [N·m]."""
    POSITION = "position"
    """Joint position target ``default_joint_pos + scale * a`` [rad], tracked by a PD controller."""


@dataclass
class ObsTerm:
    """One observation term: its name, dim, scale (scalar or per element) and optional symmetric clip."""

    name: str
    dim: int
    scale: float | list[float] = 1.0
    clip: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored in a bundle."""
        return {"name": self.name, "dim": int(self.dim), "scale": _plain_scale(self.scale), "clip": _opt(self.clip)}


@dataclass
class Gains:
    """Per-joint PD gains: ``kp`` [N·m/rad] and ``kd`` [N·m·s/rad], each of length joint count."""

    kp: list[float]
    kd: list[float]

    def to_dict(self) -> dict[str, list[float]]:
        """Plain-data form, as stored in a bundle."""
        return {"kp": [float(v) for v in self.kp], "kd": [float(v) for v in self.kd]}


@dataclass
class NetworkSpec:
    """One deployable network: architecture, weights and the meaning of its output.

    Attributes:
        arch: Architecture dict of :mod:`decap_diff.policies.networks`.
        state_dict: Weights for ``build_actor(arch)``.
        action_type: How the raw output ``a`` becomes a command.
        action_scale: Scale of ``a`` (scalar or per joint).
        pd_gains: For a position network, the PD gains it was trained with; ``None`` for a torque network.
    """

    arch: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    action_type: ActionType
    action_scale: float | list[float]
    pd_gains: Gains | None = None

    def __post_init__(self) -> None:
        self.action_type = ActionType(self.action_type)  # accept the plain string too

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored in a bundle (tensors as detached CPU copies)."""
        return {
            "arch": _plain_copy(self.arch),
            "state_dict": {key: value.detach().to("cpu", copy=True) for key, value in self.state_dict.items()},
            "action": {"type": str(ActionType(self.action_type)), "scale": _plain_scale(self.action_scale)},
            "pd_gains": None if self.pd_gains is None else self.pd_gains.to_dict(),
        }


@dataclass
class PriorSpec:
    """The decaying action prior at export (Sood et al., IROS 2024): ``w(t) * (Kp (q_ref - q) - Kd q̇)``.

    Attributes:
        schedule: Schedule name, e.g. ``"exp"``.
        weight: Prior weight w at export, in [0, 1].
        kp: Prior stiffness per joint [N·m/rad].
        kd: Prior damping per joint [N·m·s/rad].
        step: Schedule step at export [policy steps], if known.
        schedule_state: The schedule's ``state_dict()`` (plain data and tensors).
    """

    schedule: str
    weight: float
    kp: list[float]
    kd: list[float]
    step: int | None = None
    schedule_state: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored in a bundle."""
        return {
            "schedule": self.schedule,
            "weight": float(self.weight),
            "step": None if self.step is None else int(self.step),
            "kp": [float(v) for v in self.kp],
            "kd": [float(v) for v in self.kd],
            "schedule_state": _plain_copy(self.schedule_state),
        }


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


@dataclass
class PolicyBundle:
    """A trained controller with everything needed to deploy it (see the module docstring for the saved layout).

    Attributes:
        robot: Robot name, e.g. ``"go1"``.
        joint_names: Actuated joints in action order.
        default_joint_pos: Default joint positions [rad], one per joint.
        control_dt: Policy period [s].
        sim_dt: Physics step [s].
        obs_layout: Ordered observation terms.
        obs_clip: Symmetric clip of the whole observation vector.
        action_clip: Symmetric clip of the raw policy output before scaling.
        torque_limits: Symmetric joint torque limits [N·m], one per joint.
        networks: ``"torque"`` and/or ``"position"`` network.
        deployment_gains: Low-gain PD of the position-assisted controller, or ``None``.
        prior: The prior at export, or ``None`` (e.g. a position-only or imitation-only bundle).
        config: Resolved training config (plain data).
        git_commit: Commit of the training code, if known.
        created: ISO 8601 UTC creation time.
    """

    robot: str
    joint_names: list[str]
    default_joint_pos: list[float]
    control_dt: float
    sim_dt: float
    obs_layout: list[ObsTerm]
    obs_clip: float
    action_clip: float
    torque_limits: list[float]
    networks: dict[str, NetworkSpec]
    deployment_gains: Gains | None = None
    prior: PriorSpec | None = None
    config: dict[str, Any] = field(default_factory=dict)
    git_commit: str | None = None
    created: str = field(default_factory=_utc_now)

    @property
    def joint_count(self) -> int:
        """Number of actuated joints (the action dim)."""
        return len(self.joint_names)

    @property
    def obs_dim(self) -> int:
        """Observation dim (sum of the layout's term dims)."""
        return sum(int(term.dim) for term in self.obs_layout)

    @property
    def decimation(self) -> int:
        """Physics steps per policy step."""
        return round(self.control_dt / self.sim_dt)

    def network(self, name: str) -> NetworkSpec:
        """The network called ``name``; raises ``ValueError`` listing the available ones."""
        if name not in self.networks:
            raise ValueError(f"bundle has no network {name!r}; available: {sorted(self.networks)}")
        return self.networks[name]

    def actor(self, name: str) -> Actor:
        """Rebuild network ``name`` as a plain-torch deterministic actor in eval mode.

        Input: observations, shape (batch, obs_dim); output: raw actions a, shape (batch, joint_count).
        """
        spec = self.network(name)
        actor = build_actor(spec.arch, spec.state_dict)
        for parameter in actor.parameters():
            parameter.requires_grad_(False)
        return actor

    def observation(self, terms: Mapping[str, Any]) -> Any:
        """Build the observation vector from raw terms with this bundle's layout and ``obs_clip``.

        See :func:`build_observation`.
        """
        return build_observation(self.obs_layout, terms, clip=self.obs_clip)

    def action_command(self, name: str, actions: Any) -> Any:
        """Turn raw actions of network ``name`` into joint commands (numpy or torch, shape (..., joint_count)).

        The raw action is clipped to ``±action_clip`` and scaled; a torque network gives torques [N·m] (not yet
        clamped to ``torque_limits``: the controller adds its PD terms first), a position network gives joint
        position targets [rad] (``default_joint_pos + scale * a``).
        """
        spec = self.network(name)
        if isinstance(actions, torch.Tensor):
            clipped = torch.clamp(actions, -self.action_clip, self.action_clip)
            scale = _like(spec.action_scale, clipped)
            command = clipped * scale
            if spec.action_type is ActionType.POSITION:
                command = command + _like(self.default_joint_pos, clipped)
            return command
        clipped = np.clip(np.asarray(actions, dtype=float), -self.action_clip, self.action_clip)
        command = clipped * np.asarray(spec.action_scale, dtype=float)
        if spec.action_type is ActionType.POSITION:
            command = command + np.asarray(self.default_joint_pos, dtype=float)
        return command

    def to_dict(self) -> dict[str, Any]:
        """The plain-data dict :func:`save_bundle` writes (not validated; see :meth:`from_dict`)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "default_joint_pos": [float(v) for v in self.default_joint_pos],
            "control_dt": float(self.control_dt),
            "sim_dt": float(self.sim_dt),
            "obs_layout": [_as_term(term).to_dict() for term in self.obs_layout],
            "obs_clip": float(self.obs_clip),
            "action_clip": float(self.action_clip),
            "torque_limits": [float(v) for v in self.torque_limits],
            "networks": {name: spec.to_dict() for name, spec in self.networks.items()},
            "deployment_gains": None if self.deployment_gains is None else self.deployment_gains.to_dict(),
            "prior": None if self.prior is None else self.prior.to_dict(),
            "config": _plain_copy(self.config),
            "git_commit": self.git_commit,
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<bundle>", robot: str | None = None) -> PolicyBundle:
        """Validate a bundle dict (as :meth:`to_dict` makes it) and build the bundle.

        Args:
            raw: The loaded object.
            source: Name used in error messages (the file path).
            robot: If given, the robot the bundle must be for.

        Raises:
            BundleError: Naming the first invalid field and what was expected.
        """
        return _Parser(source).bundle(raw, robot)


def save_bundle(bundle: PolicyBundle, path: str | os.PathLike[str]) -> Path:
    """Validate and write a bundle atomically (temporary file in the same folder, then ``os.replace``).

    Args:
        bundle: The bundle.
        path: Destination, e.g. ``run_dir / "policy.pt"``; parent folders are created.

    Returns:
        The destination path.

    Raises:
        BundleError: If the bundle is invalid or holds non-plain data (nothing is written then).
    """
    path = Path(path)
    raw = bundle.to_dict()
    _check_plain_data(raw, str(path), "")
    PolicyBundle.from_dict(raw, source=str(path))
    with atomic_write(path) as file:
        torch.save(raw, file)
    return path


def load_bundle(path: str | os.PathLike[str], robot: str | None = None) -> PolicyBundle:
    """Load and validate a bundle with ``torch.load(path, weights_only=True)`` on the CPU.

    Args:
        path: The ``policy.pt`` file.
        robot: If given, the robot the bundle must be for.

    Returns:
        The validated bundle.

    Raises:
        BundleError: If the file is missing, not a torch archive, truncated, holds pickled code, is not a bundle, or
            any field is invalid; the message names the file, the field and what was expected.
    """
    source = str(path)
    if not os.path.isfile(path):
        raise BundleError(f"{source}: no such file")
    if not zipfile.is_zipfile(path):
        raise BundleError(
            f"{source}: not a torch.save archive (truncated, corrupt, or not written by torch.save); "
            "expected a policy bundle written by save_bundle"
        )
    # torch.load does not check the members' CRC-32: flipped bytes inside a tensor would load as weights.
    try:
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise BundleError(f"{source}: unreadable torch archive ({type(err).__name__}: {err})") from err
    if damaged is not None:
        raise BundleError(f"{source}: member {damaged!r} fails its CRC-32 check: the file was changed or damaged "
                          "after it was written; refusing to load its weights")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        # torch's message leads with advice to retry with weights_only=False, i.e. to run the file's code: keep the
        # reason (which global it refused), drop the advice
        reason = [line for line in lines if "unsupported" in line.lower() or "blocked" in line.lower()]
        detail = " ".join(reason or [line for line in lines if "weights_only" not in line])
        raise BundleError(
            f"{source}: holds objects that weights_only loading refuses ({detail}); a bundle is plain dicts, lists, "
            "numbers, strings and tensors, and a file that needs more would run code when loaded: it is not loaded"
        ) from err
    except (RuntimeError, EOFError, KeyError, ValueError, zipfile.BadZipFile, OSError) as err:
        raise BundleError(f"{source}: unreadable torch archive ({type(err).__name__}: {str(err)[:200]})") from err
    return PolicyBundle.from_dict(raw, source=source, robot=robot)


def build_observation(
    layout: Sequence[ObsTerm | Mapping[str, Any]], terms: Mapping[str, Any], clip: float | None = None
) -> Any:
    """Concatenate observation terms in layout order, each scaled and clipped as its layout entry says.

    ``obs = clip_all(concat([clip_term(terms[t.name] * t.scale) for t in layout]))``. Works on numpy arrays and
    torch tensors: if any term is a tensor, the result is a tensor on the first tensor term's device and with its
    dtype (the default dtype if that one is not floating); otherwise a numpy array. Terms not in the layout are
    ignored.

    Args:
        layout: Ordered terms (:class:`ObsTerm` or dicts with ``name``, ``dim``, ``scale``, ``clip``).
        terms: Raw (unscaled) term values by name, each of shape (..., dim) with the same leading shape.
        clip: Symmetric clip of the whole vector (the bundle's ``obs_clip``), or ``None``.

    Returns:
        The observation, shape (..., sum of dims).

    Raises:
        ValueError: If a term is missing, has the wrong last dim, or the leading shapes differ.
    """
    specs = [_as_term(term) for term in layout]
    if not specs:
        raise ValueError("observation layout is empty")
    reference = next((value for value in terms.values() if isinstance(value, torch.Tensor)), None)
    parts = []
    for spec in specs:
        if spec.name not in terms:
            raise ValueError(
                f"observation term {spec.name!r} missing; layout needs {[s.name for s in specs]}, got {sorted(terms)}"
            )
        value = terms[spec.name]
        if reference is not None:
            dtype = reference.dtype if reference.is_floating_point() else torch.get_default_dtype()
            value = torch.as_tensor(value, device=reference.device).to(dtype)
        else:
            value = np.asarray(value)
            value = value if np.issubdtype(value.dtype, np.floating) else value.astype(np.float64)
        if value.ndim == 0 or value.shape[-1] != spec.dim:
            raise ValueError(
                f"observation term {spec.name!r} has shape {tuple(value.shape)}, expected last dim {spec.dim}"
            )
        if parts and tuple(value.shape[:-1]) != tuple(parts[0].shape[:-1]):
            raise ValueError(
                f"observation term {spec.name!r} has leading shape {tuple(value.shape[:-1])}, expected "
                f"{tuple(parts[0].shape[:-1])} (that of {specs[0].name!r})"
            )
        value = value * _like(spec.scale, value)
        if spec.clip is not None:
            value = _clip(value, spec.clip)
        parts.append(value)
    obs = torch.cat(parts, dim=-1) if reference is not None else np.concatenate(parts, axis=-1)
    return obs if clip is None else _clip(obs, clip)


def _as_term(term: ObsTerm | Mapping[str, Any]) -> ObsTerm:
    if isinstance(term, ObsTerm):
        return term
    return ObsTerm(name=term["name"], dim=int(term["dim"]), scale=term.get("scale", 1.0), clip=term.get("clip"))


def _like(values: float | Sequence[float], reference: Any) -> Any:
    """A scalar or per-element list as an array/tensor matching ``reference``'s type, dtype and device."""
    if isinstance(values, int | float):
        return float(values)
    if isinstance(reference, torch.Tensor):
        return torch.as_tensor(list(values), dtype=reference.dtype, device=reference.device)
    return np.asarray(values, dtype=reference.dtype)


def _clip(value: Any, limit: float) -> Any:
    if isinstance(value, torch.Tensor):
        return torch.clamp(value, -limit, limit)
    return np.clip(value, -limit, limit)


def _plain_scale(scale: float | Sequence[float]) -> float | list[float]:
    if isinstance(scale, int | float) and not isinstance(scale, bool):
        return float(scale)
    return [float(v) for v in scale]


def _opt(value: float | None) -> float | None:
    return None if value is None else float(value)


def _plain_copy(value: Any) -> Any:
    """Copy nested dicts/lists, detaching tensors to the CPU; other leaves are kept (checked by the saver)."""
    if isinstance(value, Mapping):
        return {key: _plain_copy(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_plain_copy(item) for item in value]
    if isinstance(value, torch.Tensor):
        return value.detach().to("cpu", copy=True)
    return value


_PLAIN_LEAVES = (str, int, float, bool, type(None))


def _check_plain_data(value: Any, source: str, where: str) -> None:
    """Refuse anything ``torch.load(weights_only=True)`` would not read back as plain data."""
    kind = type(value)
    if kind in _PLAIN_LEAVES or kind is torch.Tensor:
        return
    if kind is dict:
        for key, item in value.items():
            if type(key) is not str:
                raise BundleError(
                    f"{source}: {where or 'bundle'} has key {key!r} of type {type(key).__name__}, expected str keys"
                )
            _check_plain_data(item, source, f"{where}.{key}" if where else key)
        return
    if kind in (list, tuple):
        for i, item in enumerate(value):
            _check_plain_data(item, source, f"{where}[{i}]")
        return
    raise BundleError(
        f"{source}: {where} is {kind.__module__}.{kind.__name__}, expected plain data (dict, list, str, int, float, "
        "bool, None, torch.Tensor); convert configs with OmegaConf.to_container(cfg, resolve=True) and arrays with "
        ".tolist()"
    )


class _Parser:
    """Validates a loaded bundle dict field by field; every failure names ``source`` and the field path."""

    _TOP_KEYS = (
        "format", "version", "robot", "joint_names", "default_joint_pos", "control_dt", "sim_dt", "obs_layout",
        "obs_clip", "action_clip", "torque_limits", "networks", "deployment_gains", "prior", "config", "git_commit",
        "created",
    )  # fmt: skip
    _TERM_KEYS = ("name", "dim", "scale", "clip")
    _NETWORK_KEYS = ("arch", "state_dict", "action", "pd_gains")
    _ACTION_KEYS = ("type", "scale")
    _GAIN_KEYS = ("kp", "kd")
    _PRIOR_KEYS = ("schedule", "weight", "step", "kp", "kd", "schedule_state")

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, message: str) -> NoReturn:
        raise BundleError(f"{self.source}: {message}")

    def bundle(self, raw: Any, robot: str | None) -> PolicyBundle:
        if not isinstance(raw, Mapping):
            self.fail(f"top-level object is {type(raw).__name__}, expected a dict (a policy bundle)")
        if "format" not in raw:
            keys = sorted(map(str, raw))[:10]
            self.fail(f"not a policy bundle: no 'format' key (expected {FORMAT!r}); top-level keys {keys}")
        if raw["format"] != FORMAT:
            self.fail(f"format is {raw['format']!r}, expected {FORMAT!r}")
        version = raw.get("version")
        if type(version) is not int:
            self.fail(f"version is {version!r}, expected int {VERSION}")
        if version != VERSION:
            newer = " (written by a newer decap_diff)" if version > VERSION else ""
            self.fail(f"version is {version}{newer}, expected {VERSION}")
        self.keys(raw, "", self._TOP_KEYS)

        robot_name = self.string(raw["robot"], "robot")
        if robot is not None and robot_name != robot:
            self.fail(f"robot is {robot_name!r}, expected {robot!r}")
        joint_names = self.names(raw["joint_names"], "joint_names")
        joint_count = len(joint_names)
        default_joint_pos = self.floats(raw["default_joint_pos"], "default_joint_pos", joint_count)
        control_dt = self.number(raw["control_dt"], "control_dt", positive=True)
        sim_dt = self.number(raw["sim_dt"], "sim_dt", positive=True)
        ratio = control_dt / sim_dt
        if not (ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) <= 1e-6 * ratio):
            self.fail(f"control_dt {control_dt} is {ratio:.6g} x sim_dt {sim_dt}, expected an integer multiple >= 1")
        obs_layout = self.layout(raw["obs_layout"])
        obs_dim = sum(term.dim for term in obs_layout)
        obs_clip = self.number(raw["obs_clip"], "obs_clip", positive=True, allow_inf=True)
        action_clip = self.number(raw["action_clip"], "action_clip", positive=True, allow_inf=True)
        torque_limits = self.floats(raw["torque_limits"], "torque_limits", joint_count, positive=True)

        networks = raw["networks"]
        if not isinstance(networks, Mapping) or not networks:
            self.fail(f"networks is {networks!r:.80}, expected a non-empty dict with keys from {list(NETWORK_NAMES)}")
        unknown = sorted(str(name) for name in networks if name not in NETWORK_NAMES)
        if unknown:
            self.fail(f"networks has unknown names {unknown}, expected names from {list(NETWORK_NAMES)}")
        specs = {
            name: self.network(networks[name], name, joint_count, obs_dim) for name in NETWORK_NAMES if name in networks
        }

        deployment = raw["deployment_gains"]
        deployment_gains = None if deployment is None else self.gains(deployment, "deployment_gains", joint_count)
        prior = None if raw["prior"] is None else self.prior(raw["prior"], joint_count)
        config = raw["config"]
        if not isinstance(config, Mapping):
            self.fail(f"config is {type(config).__name__}, expected a dict (the resolved training config)")
        self.finite_tensors(config, "config")
        trained_on = (config.get("env") or {}).get("robot") if isinstance(config.get("env"), Mapping) else None
        if trained_on is not None and trained_on != robot_name:
            self.fail(f"robot is {robot_name!r} but its training config says env.robot={trained_on!r}: the bundle "
                      "contradicts itself (edited or mixed up); refusing to guess which robot it is for")
        git_commit = raw["git_commit"]
        if git_commit is not None:
            git_commit = self.string(git_commit, "git_commit")
        created = self.string(raw["created"], "created")
        return PolicyBundle(
            robot=robot_name,
            joint_names=joint_names,
            default_joint_pos=default_joint_pos,
            control_dt=control_dt,
            sim_dt=sim_dt,
            obs_layout=obs_layout,
            obs_clip=obs_clip,
            action_clip=action_clip,
            torque_limits=torque_limits,
            networks=specs,
            deployment_gains=deployment_gains,
            prior=prior,
            config=dict(config),
            git_commit=git_commit,
            created=created,
        )

    def keys(self, raw: Any, where: str, expected: Sequence[str]) -> None:
        label = where or "bundle"
        if not isinstance(raw, Mapping):
            self.fail(f"{label} is {type(raw).__name__}, expected a dict with keys {list(expected)}")
        missing = [key for key in expected if key not in raw]
        if missing:
            self.fail(f"{label} is missing key {missing[0]!r}; expected keys {list(expected)}")
        unknown = sorted(str(key) for key in raw if key not in expected)
        if unknown:
            self.fail(f"{label} has unknown keys {unknown}; expected keys {list(expected)}")

    def string(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or not value:
            self.fail(f"{where} is {value!r}, expected a non-empty str")
        return value

    def names(self, value: Any, where: str) -> list[str]:
        if not isinstance(value, list | tuple) or not value:
            self.fail(f"{where} is {value!r:.80}, expected a non-empty list of str")
        names = [self.string(name, f"{where}[{i}]") for i, name in enumerate(value)]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            self.fail(f"{where} has duplicates {duplicates}, expected unique names")
        return names

    def number(
        self, value: Any, where: str, positive: bool = False, nonnegative: bool = False, allow_inf: bool = False
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(f"{where} is {value!r:.80}, expected a float")
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            self.fail(f"{where} is {value}, expected a finite float")
        if positive and not value > 0.0:
            self.fail(f"{where} is {value}, expected > 0")
        if nonnegative and not value >= 0.0:
            self.fail(f"{where} is {value}, expected >= 0")
        return value

    def floats(
        self, value: Any, where: str, length: int, positive: bool = False, nonnegative: bool = False
    ) -> list[float]:
        if not isinstance(value, list | tuple):
            self.fail(f"{where} is {type(value).__name__}, expected a list of {length} floats")
        if len(value) != length:
            self.fail(f"{where} has {len(value)} values, expected {length} (joint count)")
        return [self.number(v, f"{where}[{i}]", positive, nonnegative) for i, v in enumerate(value)]

    def scale(self, value: Any, where: str, length: int, count_name: str) -> float | list[float]:
        if isinstance(value, list | tuple):
            if len(value) != length:
                self.fail(f"{where} has {len(value)} values, expected {length} ({count_name}) or one float")
            return [self.number(v, f"{where}[{i}]") for i, v in enumerate(value)]
        return self.number(value, where)

    def layout(self, value: Any) -> list[ObsTerm]:
        if not isinstance(value, list | tuple) or not value:
            self.fail(f"obs_layout is {value!r:.80}, expected a non-empty list of terms {list(self._TERM_KEYS)}")
        terms = []
        for i, raw in enumerate(value):
            where = f"obs_layout[{i}]"
            self.keys(raw, where, self._TERM_KEYS)
            name = self.string(raw["name"], f"{where}.name")
            dim = raw["dim"]
            if type(dim) is not int or dim < 1:
                self.fail(f"{where}.dim ({name}) is {dim!r}, expected a positive int")
            scale = self.scale(raw["scale"], f"{where}.scale ({name})", dim, "term dim")
            clip = raw["clip"]
            if clip is not None:
                clip = self.number(clip, f"{where}.clip ({name})", positive=True, allow_inf=True)
            terms.append(ObsTerm(name=name, dim=dim, scale=scale, clip=clip))
        names = [term.name for term in terms]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            self.fail(f"obs_layout has duplicate term names {duplicates}, expected unique names")
        return terms

    def gains(self, raw: Any, where: str, joint_count: int) -> Gains:
        self.keys(raw, where, self._GAIN_KEYS)
        return Gains(
            kp=self.floats(raw["kp"], f"{where}.kp", joint_count, nonnegative=True),
            kd=self.floats(raw["kd"], f"{where}.kd", joint_count, nonnegative=True),
        )

    def network(self, raw: Any, name: str, joint_count: int, obs_dim: int) -> NetworkSpec:
        where = f"networks.{name}"
        self.keys(raw, where, self._NETWORK_KEYS)
        arch = raw["arch"]
        try:
            check_arch(arch)
            arch_error = None
        except ValueError as err:
            arch_error = str(err)
        if arch_error is not None:
            self.fail(f"{where}.{arch_error}")
        if arch["input_dim"] != obs_dim:
            self.fail(f"{where}.arch.input_dim is {arch['input_dim']}, expected {obs_dim} (sum of obs_layout dims)")
        if arch["output_dim"] != joint_count:
            self.fail(f"{where}.arch.output_dim is {arch['output_dim']}, expected {joint_count} (joint count)")

        state_dict = raw["state_dict"]
        if not isinstance(state_dict, Mapping):
            self.fail(f"{where}.state_dict is {type(state_dict).__name__}, expected a dict of tensors")
        expected = Actor(arch).state_dict()
        missing = [key for key in expected if key not in state_dict]
        if missing:
            self.fail(f"{where}.state_dict is missing {missing}; expected keys {list(expected)} for its arch")
        unknown = sorted(str(key) for key in state_dict if key not in expected)
        if unknown:
            self.fail(f"{where}.state_dict has unexpected keys {unknown}; expected keys {list(expected)} for its arch")
        for key, reference in expected.items():
            tensor = state_dict[key]
            label = f"{where}.state_dict[{key!r}]"
            if not isinstance(tensor, torch.Tensor) or not tensor.is_floating_point():
                self.fail(f"{label} is {type(tensor).__name__}, expected a floating-point tensor")
            if tuple(tensor.shape) != tuple(reference.shape):
                self.fail(f"{label} has shape {tuple(tensor.shape)}, expected {tuple(reference.shape)} for its arch")
            self.finite_tensor(tensor, label)

        action = raw["action"]
        self.keys(action, f"{where}.action", self._ACTION_KEYS)
        valid_types = [str(kind) for kind in ActionType]
        if action["type"] not in valid_types:
            self.fail(f"{where}.action.type is {action['type']!r}, expected one of {valid_types}")
        action_type = ActionType(action["type"])
        if action_type != name:
            self.fail(f"{where}.action.type is {action_type.value!r}, expected {name!r} (the network's name)")
        scale = self.scale(action["scale"], f"{where}.action.scale", joint_count, "joint count")
        if any(not v > 0.0 for v in np.atleast_1d(scale)):
            self.fail(f"{where}.action.scale is {scale}, expected > 0")

        pd_gains = raw["pd_gains"]
        if action_type is ActionType.POSITION:
            if pd_gains is None:
                self.fail(f"{where}.pd_gains is None, expected the PD gains the position policy was trained with")
            pd_gains = self.gains(pd_gains, f"{where}.pd_gains", joint_count)
        elif pd_gains is not None:
            kind = type(pd_gains).__name__
            self.fail(f"{where}.pd_gains is a {kind}, expected None for a {action_type.value} network")
        return NetworkSpec(
            arch=dict(arch),
            state_dict=dict(state_dict),
            action_type=action_type,
            action_scale=scale,
            pd_gains=pd_gains,
        )

    def prior(self, raw: Any, joint_count: int) -> PriorSpec:
        self.keys(raw, "prior", self._PRIOR_KEYS)
        weight = self.number(raw["weight"], "prior.weight", nonnegative=True)
        if weight > 1.0:
            self.fail(f"prior.weight is {weight}, expected a weight in [0, 1]")
        step = raw["step"]
        if step is not None and (type(step) is not int or step < 0):
            self.fail(f"prior.step is {step!r}, expected None or an int >= 0 (policy steps)")
        schedule_state = raw["schedule_state"]
        if not isinstance(schedule_state, Mapping):
            self.fail(f"prior.schedule_state is {type(schedule_state).__name__}, expected a dict")
        self.finite_tensors(schedule_state, "prior.schedule_state")
        return PriorSpec(
            schedule=self.string(raw["schedule"], "prior.schedule"),
            weight=weight,
            kp=self.floats(raw["kp"], "prior.kp", joint_count, nonnegative=True),
            kd=self.floats(raw["kd"], "prior.kd", joint_count, nonnegative=True),
            step=step,
            schedule_state=dict(schedule_state),
        )

    def finite_tensor(self, tensor: torch.Tensor, where: str) -> None:
        if tensor.is_floating_point() or tensor.is_complex():
            bad = int((~torch.isfinite(tensor)).sum())
            if bad:
                self.fail(f"{where} has {bad} non-finite values (NaN/inf), expected all finite")

    def finite_tensors(self, value: Any, where: str) -> None:
        if isinstance(value, torch.Tensor):
            self.finite_tensor(value, where)
        elif isinstance(value, Mapping):
            for key, item in value.items():
                self.finite_tensors(item, f"{where}.{key}")
        elif isinstance(value, list | tuple):
            for i, item in enumerate(value):
                self.finite_tensors(item, f"{where}[{i}]")
