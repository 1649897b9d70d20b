"""The observation-term table every simulator reads, the layout entry of a policy, and the observation builder.

:data:`OBS_TERMS` is the one definition of each term a policy may observe: its size rule, its default scale (the
training env's, legged_gym's ``obs_scales``) and whether it is indexed by joint (then it is permuted between a
policy's joint order and a simulator's). The Newton env (``decap_diff.sim.terms``) pairs each entry with the function
that reads it from a step's frame; the Drake backend builds the raw values from the plant's state. A policy's
``obs_layout`` lists :class:`ObsTerm` entries (name, dim, scale, clip) and :func:`build_observation` turns raw terms
into its observation vector.

NumPy and torch only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

JOINTS = "J"
"""Size rule of a term with one value per actuated joint."""
FEET = "F"
"""Size rule of a term with one value per foot."""


@dataclass(frozen=True)
class TermDef:
    """One observable quantity.

    Attributes:
        name: Term name, as a layout names it.
        size: ``3``, ``1`` ..., or :data:`JOINTS` / :data:`FEET` (one value per joint / per foot).
        scale: Default scale (the training env's), a float or one per element.
        meaning: What the raw value is, with its unit and frame.
    """

    name: str
    size: int | str
    scale: float | tuple[float, ...]
    meaning: str

    @property
    def joint_indexed(self) -> bool:
        """One value per joint, in the joint order of whoever built it."""
        return self.size == JOINTS

    def dim(self, joint_count: int, foot_count: int) -> int:
        """The term's dim for a robot of ``joint_count`` actuated joints and ``foot_count`` feet."""
        return {JOINTS: joint_count, FEET: foot_count}.get(self.size, self.size)  # type: ignore[arg-type]


OBS_TERMS: dict[str, TermDef] = {t.name: t for t in (
    TermDef("projected_gravity", 3, 1.0, "gravity unit vector in the base frame"),
    # legged_gym obs_scales: lin_vel 2.0 on v_x, v_y; ang_vel 0.25 on ω_z
    TermDef("commands", 3, (2.0, 2.0, 0.25), "commanded (v_x [m/s], v_y [m/s], ω_z [rad/s]) in the base frame"),
    TermDef("joint_pos_rel", JOINTS, 1.0, "joint positions minus the default pose [rad]"),
    TermDef("joint_vel", JOINTS, 0.05, "joint velocities [rad/s]"),
    TermDef("last_action", JOINTS, 1.0, "the network's previous raw output a (after action_clip)"),
    # privileged (critic) terms
    TermDef("base_lin_vel", 3, 2.0, "base linear velocity in the base frame [m/s]"),
    TermDef("base_ang_vel", 3, 0.25, "base angular velocity in the base frame [rad/s]"),
    TermDef("base_height", 1, 1.0, "base height above the ground under it [m]"),
    TermDef("foot_contact", FEET, 1.0, "1 per foot touching the ground, spec foot order"),
)}
"""Every observation term, by name (the table the Newton env and the Drake backend both read)."""

CONTROLLER_TERMS = ("commands", "last_action")
"""Terms a deployment controller supplies itself (the command it follows, each network's own last output); a
simulator supplies the others."""


def check_obs_names(names: Sequence[str]) -> None:
    """Raise ``ValueError`` naming unknown observation terms."""
    unknown = [n for n in names if n not in OBS_TERMS]
    if unknown:
        raise ValueError(f"unknown observation term(s) {unknown}; valid: {', '.join(OBS_TERMS)}")


@dataclass
class ObsTerm:
    """One entry of a policy's observation layout: its name, dim, scale (scalar or per element) and optional clip."""

    name: str
    dim: int
    scale: float | list[float] = 1.0
    clip: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored in a bundle."""
        return {"name": self.name, "dim": int(self.dim), "scale": plain_scale(self.scale),
                "clip": None if self.clip is None else float(self.clip)}


def as_term(term: ObsTerm | Mapping[str, Any]) -> ObsTerm:
    """An :class:`ObsTerm` from itself or its plain-data form."""
    if isinstance(term, ObsTerm):
        return term
    return ObsTerm(name=term["name"], dim=int(term["dim"]), scale=term.get("scale", 1.0), clip=term.get("clip"))


def plain_scale(scale: float | Sequence[float]) -> float | list[float]:
    """A scale as a float or a list of floats (plain data)."""
    if isinstance(scale, int | float) and not isinstance(scale, bool):
        return float(scale)
    return [float(v) for v in scale]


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
    specs = [as_term(term) for term in layout]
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
        value = value * like(spec.scale, value)
        if spec.clip is not None:
            value = clip_values(value, spec.clip)
        parts.append(value)
    obs = torch.cat(parts, dim=-1) if reference is not None else np.concatenate(parts, axis=-1)
    return obs if clip is None else clip_values(obs, clip)


class ObservationInterface:
    """What a policy with ``joint_names``, ``obs_layout`` and ``obs_clip`` offers (a bundle, a deployable policy)."""

    joint_names: list[str]
    obs_layout: list[ObsTerm]
    obs_clip: float

    @property
    def joint_count(self) -> int:
        """Number of actuated joints J (the action dim)."""
        return len(self.joint_names)

    @property
    def obs_dim(self) -> int:
        """Observation dim (sum of the layout's term dims)."""
        return sum(int(term.dim) for term in self.obs_layout)

    def observation(self, terms: Mapping[str, Any]) -> Any:
        """The observation, shape (..., obs_dim), from raw terms (NumPy or torch), scaled and clipped as the layout
        and ``obs_clip`` say (:func:`build_observation`)."""
        return build_observation(self.obs_layout, terms, clip=self.obs_clip)


def like(values: float | Sequence[float], reference: Any) -> Any:
    """A scalar or per-element list as an array/tensor matching ``reference``'s type, dtype and device."""
    if isinstance(values, int | float):
        return float(values)
    if isinstance(reference, torch.Tensor):
        return torch.as_tensor(list(values), dtype=reference.dtype, device=reference.device)
    return np.asarray(values, dtype=reference.dtype)


def clip_values(value: Any, limit: float) -> Any:
    """``value`` clipped to ±``limit`` (numpy or torch)."""
    if isinstance(value, torch.Tensor):
        return torch.clamp(value, -limit, limit)
    return np.clip(value, -limit, limit)
