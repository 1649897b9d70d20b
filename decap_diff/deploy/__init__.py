"""Simulator-free deployment: the policy model, the observation-term table, the controllers, one rollout loop.

A deployed policy runs the same way in every simulator: :mod:`~decap_diff.deploy.policy` loads it (a decap_diff
bundle, or a foreign ONNX/TorchScript network with a sidecar, through one validator), :mod:`~decap_diff.deploy.terms`
builds its observation from raw terms, a :mod:`~decap_diff.deploy.controllers` ``Controller`` turns the observation
into a joint command, and :func:`decap_diff.deploy.loop.run_rollouts` drives any simulator that implements the small
:class:`decap_diff.deploy.loop.Simulator` protocol, with one set of metrics (:mod:`decap_diff.metrics`), one report
format (:mod:`~decap_diff.deploy.report`) and one rerun recorder (:mod:`~decap_diff.deploy.recording`).

Backends: Newton in :mod:`decap_diff.play`, Drake in ``verify/rollout.py``. This package imports neither Warp nor
Newton nor Drake; submodules are imported explicitly.
"""
