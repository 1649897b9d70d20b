"""Plain-torch deterministic actors rebuilt from an architecture dict and a state_dict.

This module depends on torch only (no rsl_rl, no Warp), so deployment and verification code (Drake) can rebuild
a trained policy from a bundle without the training stack.

Architecture dict (``arch``), as stored in a policy bundle::

    {
        "type": "mlp",
        "input_dim": 42,                  # observation dim
        "output_dim": 12,                 # action dim (raw, unscaled policy output a)
        "hidden_dims": [512, 256, 128],
        "activation": "elu",              # one of ACTIVATIONS
        "obs_normalization": True,        # empirical normalizer (x - mean) / (std + eps) before the MLP
        "obs_normalizer_eps": 0.01,       # eps of that normalizer
        "head": {"type": "identity"},     # or {"type": "beta_mean", "action_range": [lo, hi]}
    }

The module's state_dict keys are ``obs_normalizer.mean`` and ``obs_normalizer.std`` (shape ``(input_dim,)``, only
with ``obs_normalization``) and ``mlp.<i>.weight`` / ``mlp.<i>.bias`` with ``i`` the index of each Linear in the
``Linear, act, Linear, act, ..., Linear`` sequence (the same indices rsl_rl's ``MLP`` uses).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

ARCH_TYPES = ("mlp",)
"""Valid values of ``arch["type"]``."""

# The names rsl_rl's resolve_nn_activation accepts, mapped to default-constructed torch modules.
ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "elu": nn.ELU,
    "selu": nn.SELU,
    "relu": nn.ReLU,
    "crelu": nn.CELU,
    "lrelu": nn.LeakyReLU,
    "tanh": nn.Tanh,
    "sigmoid": nn.Sigmoid,
    "softplus": nn.Softplus,
    "gelu": nn.GELU,
    "swish": nn.SiLU,
    "mish": nn.Mish,
    "identity": nn.Identity,
}
"""Valid values of ``arch["activation"]``."""

HEAD_TYPES = ("identity", "beta_mean")
"""Valid values of ``arch["head"]["type"]``: how the last Linear's output becomes the deterministic action."""

DEFAULT_OBS_NORMALIZER_EPS = 1e-2
"""eps of rsl_rl's ``EmpiricalNormalization`` (its default)."""

ARCH_KEYS = ("type", "input_dim", "output_dim", "hidden_dims", "activation", "obs_normalization")
"""Keys every architecture dict must have; ``obs_normalizer_eps`` and ``head`` are optional."""


class ObsNormalizer(nn.Module):
    """Empirical observation normalizer as rsl_rl's ``EmpiricalNormalization`` applies it in inference.

    ``y = (x - mean) / (std + eps)``, with the statistics frozen (stored as buffers).
    """

    def __init__(self, dim: int, eps: float = DEFAULT_OBS_NORMALIZER_EPS) -> None:
        """Create an identity-initialised normalizer.

        Args:
            dim: Observation dimension.
            eps: Added to the standard deviation before dividing.
        """
        super().__init__()
        self.eps = float(eps)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalize observations, shape (batch, dim)."""
        return (x - self.mean) / (self.std + self.eps)


class BetaMeanHead(nn.Module):
    """Mean of a Beta distribution from raw (alpha, beta) outputs, rescaled to an action range.

    Matches rsl_rl's ``BetaDistribution.deterministic_output``: the last Linear has ``2 * output_dim`` rows, the
    first half raw alpha, the second raw beta; ``alpha = softplus(.) + 1`` (same for beta).
    """

    def __init__(self, output_dim: int, action_range: tuple[float, float]) -> None:
        """Create the head.

        Args:
            output_dim: Action dimension.
            action_range: ``(low, high)`` the Beta mean in [0, 1] is rescaled to.
        """
        super().__init__()
        self.output_dim = output_dim
        self.range_scale = float(action_range[1]) - float(action_range[0])
        self.range_offset = float(action_range[0])

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        """Map raw outputs, shape (batch, 2 * output_dim), to actions, shape (batch, output_dim)."""
        alpha = nn.functional.softplus(raw[..., : self.output_dim]) + 1.0
        beta = nn.functional.softplus(raw[..., self.output_dim :]) + 1.0
        return (alpha / (alpha + beta)) * self.range_scale + self.range_offset


class Actor(nn.Module):
    """Deterministic actor: optional observation normalizer, MLP, deterministic output head.

    Input: observations, shape (batch, input_dim). Output: raw (unscaled) actions a, shape (batch, output_dim);
    the environment or controller applies the action scale.
    """

    def __init__(self, arch: Mapping[str, Any]) -> None:
        """Build the actor from an architecture dict (see the module docstring); raises ``ValueError`` if invalid."""
        super().__init__()
        check_arch(arch)
        input_dim = int(arch["input_dim"])
        output_dim = int(arch["output_dim"])
        hidden_dims = [int(d) for d in arch["hidden_dims"]]
        head = dict(arch.get("head", {"type": "identity"}))
        make_activation = ACTIVATIONS[arch["activation"]]

        self.input_dim = input_dim
        self.output_dim = output_dim
        if arch["obs_normalization"]:
            self.obs_normalizer: nn.Module = ObsNormalizer(
                input_dim, float(arch.get("obs_normalizer_eps", DEFAULT_OBS_NORMALIZER_EPS))
            )
        else:
            self.obs_normalizer = nn.Identity()

        if head["type"] == "beta_mean":
            mlp_output_dim = 2 * output_dim
            self.head: nn.Module = BetaMeanHead(output_dim, tuple(head["action_range"]))
        else:
            mlp_output_dim = output_dim
            self.head = nn.Identity()

        dims = [input_dim, *hidden_dims]
        layers: list[nn.Module] = []
        for dim_in, dim_out in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(dim_in, dim_out), make_activation()]
        layers.append(nn.Linear(dims[-1], mlp_output_dim))
        self.mlp = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic raw action, shape (batch, output_dim), from observations, shape (batch, input_dim)."""
        return self.head(self.mlp(self.obs_normalizer(obs)))


def check_arch(arch: Mapping[str, Any]) -> None:
    """Validate an architecture dict.

    Args:
        arch: Architecture dict (see the module docstring).

    Raises:
        ValueError: Naming the first invalid key and what was expected.
    """
    if not isinstance(arch, Mapping):
        raise ValueError(f"arch is {type(arch).__name__}, expected a dict")
    missing = [key for key in ARCH_KEYS if key not in arch]
    if missing:
        raise ValueError(f"arch is missing keys {missing}; expected keys {list(ARCH_KEYS)}")
    unknown = sorted(set(arch) - set(ARCH_KEYS) - {"obs_normalizer_eps", "head"})
    if unknown:
        raise ValueError(f"arch has unknown keys {unknown}; valid keys {[*ARCH_KEYS, 'obs_normalizer_eps', 'head']}")
    if arch["type"] not in ARCH_TYPES:
        raise ValueError(f"arch.type is {arch['type']!r}, expected one of {list(ARCH_TYPES)}")
    for key in ("input_dim", "output_dim"):
        if not _is_int(arch[key]) or arch[key] < 1:
            raise ValueError(f"arch.{key} is {arch[key]!r}, expected a positive int")
    hidden = arch["hidden_dims"]
    if not isinstance(hidden, list | tuple) or not hidden or not all(_is_int(d) and d >= 1 for d in hidden):
        raise ValueError(f"arch.hidden_dims is {hidden!r}, expected a non-empty list of positive ints")
    if arch["activation"] not in ACTIVATIONS:
        raise ValueError(f"arch.activation is {arch['activation']!r}, expected one of {list(ACTIVATIONS)}")
    if not isinstance(arch["obs_normalization"], bool):
        raise ValueError(f"arch.obs_normalization is {arch['obs_normalization']!r}, expected a bool")
    eps = arch.get("obs_normalizer_eps", DEFAULT_OBS_NORMALIZER_EPS)
    if isinstance(eps, bool) or not isinstance(eps, int | float) or not eps >= 0.0:
        raise ValueError(f"arch.obs_normalizer_eps is {eps!r}, expected a float >= 0")
    head = arch.get("head", {"type": "identity"})
    if not isinstance(head, Mapping) or head.get("type") not in HEAD_TYPES:
        raise ValueError(f"arch.head is {head!r}, expected a dict with type in {list(HEAD_TYPES)}")
    if head["type"] == "beta_mean":
        action_range = head.get("action_range")
        if (
            not isinstance(action_range, list | tuple)
            or len(action_range) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in action_range)
            or not action_range[0] < action_range[1]
        ):
            raise ValueError(f"arch.head.action_range is {action_range!r}, expected [low, high] with low < high")


def build_actor(arch: Mapping[str, Any], state_dict: Mapping[str, torch.Tensor] | None = None) -> Actor:
    """Build a deterministic actor from an architecture dict, optionally loading its weights.

    Args:
        arch: Architecture dict (see the module docstring).
        state_dict: Weights (strict: exactly the actor's keys and shapes); ``None`` keeps the fresh initialisation.

    Returns:
        The actor, in eval mode.
    """
    actor = Actor(arch)
    if state_dict is not None:
        actor.load_state_dict(state_dict, strict=True)
    return actor.eval()


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
