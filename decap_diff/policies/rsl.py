"""Extraction of a deterministic actor from an rsl_rl 5.5 ``MLPModel`` into ``(arch, state_dict)``.

The result rebuilds with :func:`decap_diff.policies.networks.build_actor` into a plain-torch module whose output
equals ``model(obs)`` in eval mode (the distribution's deterministic output). This module is the only place the
policy code reads rsl_rl internals; the bundle itself never imports rsl_rl.
"""

from __future__ import annotations

from typing import Any

import torch
from rsl_rl.models import CNNModel, MLPModel, RNNModel
from rsl_rl.modules import EmpiricalNormalization
from rsl_rl.modules.distribution import BetaDistribution, GaussianDistribution, HeteroscedasticGaussianDistribution
from torch import nn

from decap_diff.policies.networks import ACTIVATIONS, build_actor


def extract_actor(model: MLPModel) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Extract the deterministic actor of an rsl_rl ``MLPModel``.

    Supported: plain ``MLPModel`` (not CNN/RNN), with or without empirical observation normalization, with no
    distribution, a ``GaussianDistribution``, a ``HeteroscedasticGaussianDistribution`` (its std rows are dropped)
    or a ``BetaDistribution`` (the Beta mean is rebuilt as a head).

    Args:
        model: The trained actor model, e.g. ``runner.alg.actor``.

    Returns:
        ``(arch, state_dict)``: the architecture dict of :mod:`decap_diff.policies.networks` and its weights as
        detached, contiguous CPU copies.

    Raises:
        TypeError: If the model is not a supported rsl_rl model.
        ValueError: If its layers do not follow the ``Linear, act, ..., Linear`` pattern rsl_rl's ``MLP`` builds.
    """
    if not isinstance(model, MLPModel) or isinstance(model, CNNModel | RNNModel):
        raise TypeError(f"expected an rsl_rl MLPModel (not CNN/RNN), got {type(model).__name__}")

    distribution = model.distribution
    linears, activation = _parse_mlp(model.mlp)
    input_dim = linears[0].in_features
    if input_dim != model.obs_dim:
        raise ValueError(f"first Linear takes {input_dim} inputs, expected the model's obs_dim {model.obs_dim}")
    output_dim = _distribution_output_dim(distribution)
    if output_dim is None:
        output_dim = linears[-1].out_features
    two_rows = isinstance(distribution, HeteroscedasticGaussianDistribution | BetaDistribution)
    expected_rows = 2 * output_dim if two_rows else output_dim
    if linears[-1].out_features != expected_rows:
        raise ValueError(f"last Linear has {linears[-1].out_features} outputs, expected {expected_rows}")

    head: dict[str, Any] = {"type": "identity"}
    if isinstance(distribution, BetaDistribution):
        low, high = distribution.action_range
        head = {"type": "beta_mean", "action_range": [float(low), float(high)]}

    state_dict: dict[str, torch.Tensor] = {}
    arch: dict[str, Any] = {
        "type": "mlp",
        "input_dim": int(input_dim),
        "output_dim": int(output_dim),
        "hidden_dims": [int(layer.out_features) for layer in linears[:-1]],
        "activation": activation,
        "obs_normalization": bool(model.obs_normalization),
        "head": head,
    }
    if model.obs_normalization:
        normalizer = model.obs_normalizer
        if not isinstance(normalizer, EmpiricalNormalization):
            raise TypeError(f"expected an EmpiricalNormalization obs_normalizer, got {type(normalizer).__name__}")
        arch["obs_normalizer_eps"] = float(normalizer.eps)
        state_dict["obs_normalizer.mean"] = _copy(normalizer.mean)
        state_dict["obs_normalizer.std"] = _copy(normalizer.std)

    for i, layer in enumerate(linears):
        weight, bias = layer.weight, layer.bias
        if i == len(linears) - 1 and isinstance(distribution, HeteroscedasticGaussianDistribution):
            # The MLP emits [mean; std] as 2 * output_dim rows; the deterministic output is the mean rows.
            weight, bias = weight[:output_dim], bias[:output_dim]
        state_dict[f"mlp.{2 * i}.weight"] = _copy(weight)
        state_dict[f"mlp.{2 * i}.bias"] = _copy(bias)

    build_actor(arch, state_dict)  # fails here, not at load time, if the extraction is inconsistent
    return arch, state_dict


def _distribution_output_dim(distribution: nn.Module | None) -> int | None:
    """Action dim of the model's distribution; ``None`` when the model has none (read from the last Linear)."""
    if distribution is None:
        return None
    if isinstance(distribution, GaussianDistribution | BetaDistribution):
        # HeteroscedasticGaussianDistribution subclasses GaussianDistribution; both keep output_dim.
        return int(distribution.output_dim)
    raise TypeError(
        f"unsupported distribution {type(distribution).__name__}; supported: GaussianDistribution, "
        "HeteroscedasticGaussianDistribution, BetaDistribution or none"
    )


def _parse_mlp(mlp: nn.Module) -> tuple[list[nn.Linear], str]:
    """Split an rsl_rl ``MLP`` into its Linear layers and the activation name, checking the layer pattern."""
    if not isinstance(mlp, nn.Sequential):
        raise TypeError(f"expected the model's mlp to be an rsl_rl MLP (nn.Sequential), got {type(mlp).__name__}")
    # Iterate the Sequential, not children(): rsl_rl registers one activation instance at several indices and
    # children() yields each module once.
    layers = list(mlp)
    if layers and isinstance(layers[-1], nn.Unflatten):
        layers = layers[:-1]  # reshape of the last Linear's output to (2, output_dim); the head handles it
    linears = layers[0::2]
    activations = layers[1::2]
    if (
        len(layers) < 3
        or len(layers) % 2 == 0
        or not all(isinstance(layer, nn.Linear) for layer in linears)
        or any(layer.bias is None for layer in linears)
    ):
        pattern = ", ".join(type(layer).__name__ for layer in layers)
        raise ValueError(f"expected MLP layers Linear, act, ..., Linear (with biases), got [{pattern}]")
    names = {_activation_name(layer) for layer in activations}
    if len(names) != 1 or None in names:
        found = ", ".join(repr(layer) for layer in activations)
        raise ValueError(f"expected one default-constructed activation of {list(ACTIVATIONS)}, got [{found}]")
    return linears, names.pop()


def _activation_name(layer: nn.Module) -> str | None:
    """Name of a default-constructed activation module in ``ACTIVATIONS``, else ``None``."""
    for name, make in ACTIVATIONS.items():
        reference = make()
        if type(layer) is type(reference) and repr(layer) == repr(reference):
            return name
    return None


def _copy(tensor: torch.Tensor) -> torch.Tensor:
    return tensor.detach().to(device="cpu", copy=True).contiguous()
