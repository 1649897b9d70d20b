"""The policy bundle (``policy.pt``): one file that carries a trained controller from training to deployment.

Split by concern: :mod:`~decap_diff.policies.bundle.format` (the dataclasses and the saved layout),
:mod:`~decap_diff.policies.bundle.validate` (the field validator bundles and sidecars share),
:mod:`~decap_diff.policies.bundle.io` (:func:`save_bundle`, :func:`load_bundle`); network exports live in
:mod:`decap_diff.policies.export`. Imports only torch, numpy and the standard library.
"""

from __future__ import annotations

from decap_diff.deploy.terms import build_observation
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
from decap_diff.policies.bundle.io import load_bundle, save_bundle

__all__ = [
    "FORMAT", "NETWORK_NAMES", "VERSION", "ActionType", "BundleError", "Gains", "NetworkSpec", "ObsTerm",
    "PolicyBundle", "PriorSpec", "build_observation", "load_bundle", "save_bundle",
]  # fmt: skip
