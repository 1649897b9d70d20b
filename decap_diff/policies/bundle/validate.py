"""The one field validator of deployable policies: a bundle's fields and a foreign network's sidecar.

:class:`Fields` checks one field at a time (types, counts, signs, finiteness, key sets) and raises
:class:`~decap_diff.policies.bundle.format.BundleError` naming the file, the field path and what was expected;
:class:`BundleParser` validates a whole loaded bundle with it, and the sidecar parser of foreign networks
(:mod:`decap_diff.deploy.sidecar`) reads its fields with the same checks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NoReturn

import numpy as np
import torch

from decap_diff.policies.bundle.format import (
    FORMAT,
    NETWORK_NAMES,
    VERSION,
    ActionType,
    BundleError,
    Gains,
    NetworkSpec,
    ObsTerm,
    PolicyBundle,
    PriorSpec,
)
from decap_diff.policies.networks import Actor, check_arch


class Fields:
    """Validates fields of one document (a bundle dict, a sidecar); every failure names ``source`` and the field.

    Args:
        source: The file (first word of every message).
        document: What the file is, for messages about the top level (``bundle``, ``sidecar``).
    """

    _TERM_KEYS = ("name", "dim", "scale", "clip")
    _GAIN_KEYS = ("kp", "kd")

    def __init__(self, source: str, document: str = "bundle") -> None:
        self.source = source
        self.document = document

    def fail(self, message: str) -> NoReturn:
        """Raise :class:`BundleError` with ``source: message``."""
        raise BundleError(f"{self.source}: {message}")

    def keys(self, raw: Any, where: str, expected: Sequence[str], optional: Sequence[str] = ()) -> None:
        """``raw`` is a dict with every key of ``expected``, any of ``optional`` and no other."""
        label = where or self.document
        allowed = [*expected, *optional]
        if not isinstance(raw, Mapping):
            self.fail(f"{label} is {type(raw).__name__}, expected a dict with keys {allowed}")
        missing = [key for key in expected if key not in raw]
        if missing:
            self.fail(f"{label} is missing key {missing[0]!r}; expected keys {allowed}")
        unknown = sorted(str(key) for key in raw if key not in allowed)
        if unknown:
            self.fail(f"{label} has unknown keys {unknown}; expected keys {allowed}")

    def string(self, value: Any, where: str) -> str:
        """A non-empty str."""
        if not isinstance(value, str) or not value:
            self.fail(f"{where} is {value!r}, expected a non-empty str")
        return value

    def names(self, value: Any, where: str) -> list[str]:
        """A non-empty list of unique non-empty names."""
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
        """A float (not a bool), finite unless ``allow_inf``, with the sign asked for."""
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
        self, value: Any, where: str, length: int, positive: bool = False, nonnegative: bool = False,
        broadcast: bool = False,
    ) -> list[float]:
        """``length`` finite floats (one per joint); with ``broadcast`` a single number stands for all of them."""
        if broadcast and isinstance(value, int | float) and not isinstance(value, bool):
            value = [value] * length
        if not isinstance(value, list | tuple):
            self.fail(f"{where} is {type(value).__name__}, expected a list of {length} floats")
        if len(value) != length:
            self.fail(f"{where} has {len(value)} values, expected {length} (joint count)")
        return [self.number(v, f"{where}[{i}]", positive, nonnegative) for i, v in enumerate(value)]

    def scale(self, value: Any, where: str, length: int, count_name: str) -> float | list[float]:
        """One float, or ``length`` of them (one per element)."""
        if isinstance(value, list | tuple):
            if len(value) != length:
                self.fail(f"{where} has {len(value)} values, expected {length} ({count_name}) or one float")
            return [self.number(v, f"{where}[{i}]") for i, v in enumerate(value)]
        return self.number(value, where)

    def per_joint(self, value: Any, where: str, joint_names: Sequence[str]) -> list[float]:
        """One float per joint: a list in ``joint_names`` order or a ``{joint: value}`` mapping naming each once."""
        if isinstance(value, Mapping):
            if set(value) != set(joint_names):
                self.fail(f"{where} names {sorted(map(str, value))}, expected exactly joint_names")
            value = [value[name] for name in joint_names]
        return self.floats(value, where, len(joint_names))

    def layout(self, value: Any, defaults: bool = False) -> list[ObsTerm]:
        """An observation layout: a non-empty list of uniquely named terms ``{name, dim, scale, clip}``.

        With ``defaults`` (sidecars) ``scale`` (1.0) and ``clip`` (none) may be left out.
        """
        required, optional = (self._TERM_KEYS[:2], self._TERM_KEYS[2:]) if defaults else (self._TERM_KEYS, ())
        if not isinstance(value, list | tuple) or not value:
            self.fail(f"obs_layout is {value!r:.80}, expected a non-empty list of terms {list(self._TERM_KEYS)}")
        terms = []
        for i, raw in enumerate(value):
            where = f"obs_layout[{i}]"
            self.keys(raw, where, required, optional)
            name = self.string(raw["name"], f"{where}.name")
            dim = raw["dim"]
            if type(dim) is not int or dim < 1:
                self.fail(f"{where}.dim ({name}) is {dim!r}, expected a positive int")
            scale = self.scale(raw.get("scale", 1.0), f"{where}.scale ({name})", dim, "term dim")
            clip = raw.get("clip")
            if clip is not None:
                clip = self.number(clip, f"{where}.clip ({name})", positive=True, allow_inf=True)
            terms.append(ObsTerm(name=name, dim=dim, scale=scale, clip=clip))
        names = [term.name for term in terms]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            self.fail(f"obs_layout has duplicate term names {duplicates}, expected unique names")
        return terms

    def gains(self, raw: Any, where: str, joint_count: int, broadcast: bool = False) -> Gains:
        """PD gains ``{kp, kd}``, each one float >= 0 per joint (with ``broadcast``, one for all)."""
        self.keys(raw, where, self._GAIN_KEYS)
        return Gains(
            kp=self.floats(raw["kp"], f"{where}.kp", joint_count, nonnegative=True, broadcast=broadcast),
            kd=self.floats(raw["kd"], f"{where}.kd", joint_count, nonnegative=True, broadcast=broadcast),
        )


class BundleParser(Fields):
    """Validates a loaded bundle dict field by field; every failure names ``source`` and the field path."""

    _TOP_KEYS = (
        "format", "version", "robot", "joint_names", "default_joint_pos", "control_dt", "sim_dt", "obs_layout",
        "obs_clip", "action_clip", "torque_limits", "networks", "deployment_gains", "prior", "config", "git_commit",
        "created",
    )  # fmt: skip
    _NETWORK_KEYS = ("arch", "state_dict", "action", "pd_gains")
    _ACTION_KEYS = ("type", "scale")
    _PRIOR_KEYS = ("schedule", "weight", "step", "kp", "kd", "schedule_state")

    def bundle(self, raw: Any, robot: str | None) -> PolicyBundle:
        """The validated :class:`PolicyBundle` of ``raw`` (for ``robot``, if given)."""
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
