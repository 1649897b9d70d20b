"""rsl-rl-lib's PPO update without host round trips, optionally replayed as one CUDA graph per minibatch.

rsl-rl-lib's ``PPO.update`` reads the host four times per minibatch (the adaptive learning rate compares the KL
divergence on the host, three ``.item()`` calls fetch the losses) and launches a few hundred small kernels per
minibatch; at 4096 worlds it is launch-bound. :class:`SyncFreeUpdate` keeps the same minibatches (the same
``torch.randperm`` draw), the same losses and the same learning-rate rule, but holds the rate in a device tensor
that Adam reads directly and sums the losses on the device: one host read per update, at its end. That alone is
not faster (H100: 0.229 s per update against rsl-rl-lib's 0.220 s); it is what makes the update capturable.

On CUDA, ``graph=True`` captures one minibatch step (forward, losses, backward, gradient clipping, Adam and the
rate rule) as a CUDA graph over static buffers and replays it for every minibatch: 0.036 s per update on an H100
(``benchmarks/h100_update_550e331.json``), and a PPO iteration in 0.214 s instead of 0.438 s. The first update runs
its first minibatches eagerly (the warm-up the capture needs).

Equivalence: from the same networks, storage and seed, the sync-free update gives rsl-rl-lib's learning rate and
its parameters within float32 rounding (CPU, ``tests/test_update.py``: at most 3e-6 after one update, where a step
moves a weight about 3e-3); the graph replays the sync-free step bit-identically (H100, ``bench update``). Unlike
rsl-rl-lib's update, it draws no unused action sample, so the rollouts after it draw other noise.
"""

from __future__ import annotations

import logging
from itertools import chain

import torch
from torch import nn

log = logging.getLogger(__name__)

GRAPH_WARMUP_STEPS = 3
"""Eager minibatch steps before the capture (PyTorch's advice for whole-network capture: autograd and the allocator
settle first)."""

LR_MIN, LR_MAX, LR_FACTOR = 1e-5, 1e-2, 1.5
"""rsl-rl-lib's adaptive rule: divide by 1.5 when KL > 2 x desired, multiply when KL < desired / 2, within bounds."""


def adaptive_learning_rate(lr: torch.Tensor, kl_mean: torch.Tensor, desired_kl: float) -> torch.Tensor:
    """rsl-rl-lib's adaptive rate as tensor arithmetic (no host read): the next rate for a minibatch's KL."""
    lower = torch.clamp(lr / LR_FACTOR, min=LR_MIN)
    higher = torch.clamp(lr * LR_FACTOR, max=LR_MAX)
    grow = (kl_mean < desired_kl / 2.0) & (kl_mean > 0.0)
    return torch.where(kl_mean > desired_kl * 2.0, lower, torch.where(grow, higher, lr))


class SyncFreeUpdate:
    """PPO's update for rsl-rl-lib's ``PPO`` (feed-forward actor and critic, one device; none of RND, symmetry,
    per-minibatch advantage normalisation or mixed precision, which this library does not configure).

    Replaces ``alg.optimizer`` by Adam over the same parameters with the rate in a device tensor (state carried
    over), and ``alg.update`` by :meth:`update`. ``alg.learning_rate`` is refreshed after every update, so
    checkpoints and logs read it as before.

    Args:
        alg: rsl-rl-lib PPO, built by :func:`decap_diff.policies.ppo.build_ppo`.
        graph: Capture one minibatch step as a CUDA graph and replay it (CUDA only).
    """

    def __init__(self, alg, graph: bool = False) -> None:
        if (alg.rnd or alg.symmetry or alg.actor.is_recurrent or alg.critic.is_recurrent or alg.is_multi_gpu
                or alg.normalize_advantage_per_mini_batch or alg.use_mixed_precision):
            raise ValueError("the sync-free PPO update covers feed-forward networks on one device without RND, "
                             "symmetry, per-minibatch advantage normalisation or mixed precision; use ppo.update=rsl")
        self.alg = alg
        self.device = torch.device(alg.device)
        self.graph = graph and self.device.type == "cuda"
        if graph and not self.graph:
            log.info("ppo.update=graph: no CUDA device, the update runs sync-free without a graph")
        self.lr = torch.tensor(float(alg.learning_rate), device=self.device)
        self._sums = torch.zeros(3, device=self.device)  # value, surrogate, entropy
        self._cuda_graph = None
        self._warmups = 0
        self._static: dict[str, torch.Tensor] = {}
        self._install_optimizer()
        alg.update = self.update

    def _install_optimizer(self) -> None:
        """Adam over the PPO parameters, reading :attr:`lr`; the old optimizer's state moves over."""
        alg = self.alg
        params = list(dict.fromkeys(chain(alg.actor.parameters(), alg.critic.parameters())))
        old = alg.optimizer.state_dict()
        capturable = self.device.type == "cuda"
        # a tensor rate needs capturable Adam on CUDA; on the CPU the single-tensor Adam reads it (a host read
        # there costs nothing)
        alg.optimizer = torch.optim.Adam(params, lr=self.lr, capturable=capturable,
                                         foreach=True if capturable else False)
        alg.optimizer.load_state_dict(old)
        self._bind_rate()

    def _bind_rate(self) -> None:
        """Point every parameter group at :attr:`lr` (``load_state_dict`` puts the saved rate back in)."""
        self.lr.fill_(float(self.alg.learning_rate))
        for group in self.alg.optimizer.param_groups:
            group["lr"] = self.lr
            group["capturable"] = self.device.type == "cuda"
        for state in self.alg.optimizer.state.values():  # capturable Adam keeps its step counts on the device
            if "step" in state:
                state["step"] = torch.as_tensor(state["step"], dtype=torch.float32, device=self.device)

    def update(self) -> dict[str, float]:
        """One PPO update over the stored rollout; returns the mean losses (one host read)."""
        alg = self.alg
        if any(group["lr"] is not self.lr for group in alg.optimizer.param_groups):
            self._bind_rate()  # a checkpoint was loaded into the optimizer since the last update
            self._cuda_graph, self._warmups = None, 0  # a captured graph would read the replaced state
        storage = alg.storage
        batch_size = storage.num_envs * storage.num_transitions_per_env
        mini_batches, epochs = alg.num_mini_batches, alg.num_learning_epochs
        indices = torch.randperm(batch_size, requires_grad=False, device=alg.device)  # rsl-rl-lib's one draw
        flat = {
            "observations": storage.observations.flatten(0, 1),
            "actions": storage.actions.flatten(0, 1),
            "values": storage.values.flatten(0, 1),
            "returns": storage.returns.flatten(0, 1),
            "old_log_prob": storage.actions_log_prob.flatten(0, 1),
            "advantages": storage.advantages.flatten(0, 1),
            "old_mean": storage.distribution_params[0].flatten(0, 1),
            "old_std": storage.distribution_params[1].flatten(0, 1),
        }
        self._sums.zero_()
        even = batch_size % mini_batches == 0
        for _ in range(epochs):
            for i in range(mini_batches):
                batch = indices[i * batch_size // mini_batches:(i + 1) * batch_size // mini_batches]
                if self.graph and even:
                    self._graph_step(flat, batch)
                else:
                    self._step({k: v[batch] for k, v in flat.items()})
        alg.actor.update_normalization(flat["observations"])
        alg.critic.update_normalization(flat["observations"])
        values = (torch.cat([self._sums / (epochs * mini_batches), self.lr.reshape(1)])).tolist()
        alg.learning_rate = values[3]
        storage.clear()
        return {"value": values[0], "surrogate": values[1], "entropy": values[2]}

    def _step(self, batch: dict) -> None:
        """One minibatch: rsl-rl-lib's losses and rate rule, Adam step; losses added to :attr:`_sums`."""
        alg = self.alg
        # rsl-rl-lib calls actor(obs, stochastic_output=True), which also samples an action it never uses; the
        # distribution alone is set here (a sample inside a CUDA graph capture fails, and costs launches)
        alg.actor.distribution.update(alg.actor.mlp(alg.actor.get_latent(batch["observations"])))
        log_prob = alg.actor.get_output_log_prob(batch["actions"])
        values = alg.critic(batch["observations"])
        params = alg.actor.output_distribution_params
        entropy = alg.actor.output_entropy
        if alg.desired_kl is not None and alg.schedule == "adaptive":
            with torch.no_grad():
                kl = alg.actor.get_kl_divergence((batch["old_mean"], batch["old_std"]), params)
                self.lr.copy_(adaptive_learning_rate(self.lr, torch.mean(kl), alg.desired_kl))
        advantages = batch["advantages"].squeeze(-1)
        ratio = torch.exp(log_prob - batch["old_log_prob"].squeeze(-1))
        surrogate = -advantages * ratio
        surrogate_clipped = -advantages * torch.clamp(ratio, 1.0 - alg.clip_param, 1.0 + alg.clip_param)
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
        if alg.use_clipped_value_loss:
            clipped = batch["values"] + (values - batch["values"]).clamp(-alg.clip_param, alg.clip_param)
            value_loss = torch.max((values - batch["returns"]).pow(2), (clipped - batch["returns"]).pow(2)).mean()
        else:
            value_loss = (batch["returns"] - values).pow(2).mean()
        entropy_mean = entropy.mean()
        loss = surrogate_loss + alg.value_loss_coef * value_loss - alg.entropy_coef * entropy_mean
        alg.optimizer.zero_grad(set_to_none=not self.graph)
        loss.backward()
        nn.utils.clip_grad_norm_(alg.actor.parameters(), alg.max_grad_norm)
        nn.utils.clip_grad_norm_(alg.critic.parameters(), alg.max_grad_norm)
        alg.optimizer.step()
        with torch.no_grad():
            self._sums += torch.stack([value_loss.detach(), surrogate_loss.detach(), entropy_mean.detach()])

    def _graph_step(self, flat: dict, batch: torch.Tensor) -> None:
        """:meth:`_step` on static buffers: gathered outside, replayed as a CUDA graph once captured."""
        if not self._static:
            self._static = {k: torch.empty((len(batch), *v.shape[1:]), dtype=v.dtype, device=v.device)
                            for k, v in flat.items() if k != "observations"}
            self._static_obs = flat["observations"][batch].clone()
        for key, buffer in self._static.items():
            torch.index_select(flat[key], 0, batch, out=buffer)
        for key in self._static_obs.keys():
            torch.index_select(flat["observations"][key], 0, batch, out=self._static_obs[key])
        static = dict(self._static, observations=self._static_obs)
        if self._cuda_graph is not None:
            self._cuda_graph.replay()
            return
        if self._warmups < GRAPH_WARMUP_STEPS:  # eager minibatch steps on a side stream: the capture's warm-up
            side = torch.cuda.Stream(self.device)
            side.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(side):
                self._step(static)
            torch.cuda.current_stream(self.device).wait_stream(side)
            self._warmups += 1
            return
        self.alg.optimizer.zero_grad(set_to_none=True)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            self._step(static)
        self._cuda_graph = graph
        graph.replay()  # the capture recorded the step without running it
