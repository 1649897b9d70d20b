"""Data-parallel training over several processes: ``torchrun --nproc_per_node=N -m decap_diff.train robot=go1``.

One process (rank) per GPU; every rank simulates its own ``sim.world_count`` Newton worlds on its own device
(``cuda:LOCAL_RANK``; with ``sim.device=cpu`` every rank runs on the CPU, over gloo) and the ranks train one
policy together:

- **Batch.** ``sim.world_count`` is per rank: one PPO iteration consumes ``world_count x num_steps_per_env x
  world_size`` transitions (``effective_batch`` in ``summary.json``). Each rank's minibatches are a
  ``1/world_size`` share of the global minibatch.
- **Seeds.** Rank r seeds its environment and its action sampling with ``train.seed + r``; the networks are
  broadcast from rank 0 when PPO is built, so they start identical.
- **Updates.** rsl-rl-lib's PPO gets ``multi_gpu_cfg`` and averages the gradients over the ranks after every
  backward pass; for the adaptive learning rate it averages the KL over the ranks and broadcasts rank 0's rate,
  so every rank takes the same optimizer step and the parameters stay bit-identical (checked at the end of each
  stage: ``param_digests`` / ``params_in_sync`` in the stage record).
- **Statistics.** The per-iteration episode statistics are reduced over the ranks before they are logged and
  before they feed a schedule (the adaptive schedule sees the job's tracking error, the same on every rank);
  a learnable schedule is updated on rank 0 and its state broadcast.
- **Output.** Only rank 0 writes (TensorBoard, checkpoints, progress lines, ``summary.json``,
  ``imitation.npz``, the bundle and ONNX) and only rank 0 collects imitation data and runs the prior-free
  evaluation; the other ranks wait at a barrier. Ranks > 0 print nothing and keep Hydra's files out of the run
  directory; all ranks share rank 0's run directory (a default ``hydra.run.dir`` gets rank 0's time stamp).
- **Resume.** ``resume=true hydra.run.dir=DIR`` works the same: every rank loads the same checkpoints.

Not supported under torchrun: Hydra multirun (``-m``).
"""

from __future__ import annotations

import datetime
import hashlib
import logging
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

log = logging.getLogger(__name__)

# torchrun stops every worker when one fails, so a long timeout only bounds a genuine hang; it must cover rank 0's
# solo work (imitation collection, evaluation, export, first-use kernel compilation) while the others wait.
TIMEOUT = datetime.timedelta(hours=2)
CONFIG_YAML = Path(__file__).resolve().parent / "conf" / "config.yaml"

# How a per-rank statistic of LeggedEnv.pop_episode_stats becomes the job's: counts add up, per-episode means
# are weighted by the episodes each rank finished, RMS errors combine as RMS (equal samples per rank), the rest
# is the mean over ranks.
_SUMMED = ("Episode/finished", "Sim/nonfinite_resets")
_EPISODE_WEIGHTED = ("Episode_Reward/", "Episode/length")
_RMS = ("_rmse",)


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in a torchrun job; the default is a single process (every method a no-op).

    Attributes:
        rank: Global rank (``RANK``).
        local_rank: Rank on this host (``LOCAL_RANK``), which picks the GPU.
        world_size: Number of processes (``WORLD_SIZE``).
    """

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def enabled(self) -> bool:
        """Whether there is more than one process."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Whether this is rank 0, the only rank that writes files and prints progress."""
        return self.rank == 0

    def multi_gpu_cfg(self) -> dict | None:
        """rsl-rl-lib's ``multi_gpu`` runner entry (``PPO(multi_gpu_cfg=...)``); None for one process."""
        if not self.enabled:
            return None
        return {"global_rank": self.rank, "local_rank": self.local_rank, "world_size": self.world_size}

    def device(self, requested: str) -> str:
        """This rank's simulation device for ``sim.device=requested``.

        With one process: ``requested``, or ``cuda:0``/``cpu`` when empty. Under torchrun: ``cpu`` stays ``cpu``;
        empty, ``cuda`` and ``cuda:LOCAL_RANK`` give ``cuda:LOCAL_RANK`` (or ``cpu`` for empty without CUDA).

        Raises:
            ValueError: Under torchrun, for another GPU than ``cuda:LOCAL_RANK`` or a local rank without a GPU.
        """
        from decap_diff.sim.model import resolve_device

        expected = f"cuda:{self.local_rank}"
        if self.enabled and requested not in ("", "cpu", "cuda", expected):
            raise ValueError(f"sim.device={requested} on local rank {self.local_rank}: under torchrun each rank "
                             f"simulates on its own GPU; use sim.device=cuda (or leave it empty) or sim.device=cpu")
        device = resolve_device(requested)
        if not self.enabled or not device.startswith("cuda"):
            return device
        count = torch.cuda.device_count()
        if self.local_rank >= count:
            raise ValueError(f"local rank {self.local_rank} has no GPU ({count} visible): start at most {count} "
                             f"processes per node, or pass sim.device=cpu")
        return expected

    # --- collectives (host-side, over gloo; no-ops for one process) -----------------------------------------------

    def barrier(self) -> None:
        """Wait until every rank gets here."""
        if self.enabled:
            # A CPU all-reduce rather than dist.barrier(): it goes to gloo even when NCCL is the CUDA backend, so
            # ranks waiting for rank 0's solo work neither spin a GPU nor meet NCCL's watchdog.
            torch.distributed.all_reduce(torch.zeros(1))

    def broadcast_object(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank (picklable objects)."""
        if not self.enabled:
            return obj
        box = [obj if self.is_main else None]
        torch.distributed.broadcast_object_list(box, src=0, device=torch.device("cpu"))
        return box[0]

    def gather_objects(self, obj: Any) -> list:
        """Every rank's ``obj``, in rank order, on every rank."""
        if not self.enabled:
            return [obj]
        out = [None] * self.world_size
        torch.distributed.all_gather_object(out, obj)
        return out

    def broadcast_state(self, stateful) -> None:
        """Load rank 0's ``state_dict()`` of ``stateful`` (a schedule, ...) into it on the other ranks."""
        if not self.enabled:
            return
        state = self.broadcast_object(stateful.state_dict() if self.is_main else None)
        if not self.is_main:
            stateful.load_state_dict(state)

    def reduce_stats(self, stats: dict[str, float]) -> dict[str, float]:
        """The job's episode statistics from every rank's ``LeggedEnv.pop_episode_stats()`` (see ``_SUMMED``...).

        Raises:
            RuntimeError: If the ranks report different statistics (they run the same configuration).
        """
        if not self.enabled:
            return stats
        keys = list(stats)
        if any(other != keys for other in self.gather_objects(keys)):
            raise RuntimeError(f"rank {self.rank}: the ranks report different episode statistics")
        finished = float(stats.get("Episode/finished", 0.0))
        rules = [_stat_rule(key) for key in keys]
        packed = [stats[k] * finished if r == "weighted" else stats[k] ** 2 if r == "rms" else stats[k]
                  for k, r in zip(keys, rules, strict=True)]
        total = torch.tensor([*packed, finished], dtype=torch.float64)
        torch.distributed.all_reduce(total)
        values, finished_total = total[:-1].tolist(), float(total[-1])
        out = {}
        for key, rule, value in zip(keys, rules, values, strict=True):
            if rule == "sum":
                out[key] = value
            elif rule == "weighted":
                out[key] = value / finished_total if finished_total > 0 else 0.0
            elif rule == "rms":
                out[key] = (value / self.world_size) ** 0.5
            else:
                out[key] = value / self.world_size
        return out


SINGLE = DistInfo()


def _stat_rule(key: str) -> str:
    if key in _SUMMED:
        return "sum"
    if key.startswith(_EPISODE_WEIGHTED):
        return "weighted"
    if key.endswith(_RMS):
        return "rms"
    return "mean"


def from_env() -> DistInfo:
    """The torchrun placement from ``RANK``, ``LOCAL_RANK`` and ``WORLD_SIZE`` (a single process without them).

    Raises:
        ValueError: If the variables are inconsistent.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return SINGLE
    if "RANK" not in os.environ or "LOCAL_RANK" not in os.environ:
        raise ValueError(f"WORLD_SIZE={world_size} but RANK or LOCAL_RANK is unset: launch with torchrun")
    info = DistInfo(int(os.environ["RANK"]), int(os.environ["LOCAL_RANK"]), world_size)
    if not (0 <= info.rank < world_size and 0 <= info.local_rank < world_size):
        raise ValueError(f"RANK={info.rank}, LOCAL_RANK={info.local_rank} must lie in [0, WORLD_SIZE={world_size})")
    return info


def init() -> DistInfo:
    """Join the torchrun job (once per process; later calls just return the placement).

    Uses gloo for CPU tensors and, where CUDA and NCCL are present, NCCL for CUDA tensors; sets
    ``NCCL_NVLS_ENABLE=0`` unless it is already set (NVLink multicast is kept off) and binds this process to
    ``cuda:LOCAL_RANK``.
    """
    info = from_env()
    if not info.enabled or torch.distributed.is_initialized():
        return info
    os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
    cuda = torch.cuda.is_available() and torch.distributed.is_nccl_available()
    if cuda and info.local_rank < torch.cuda.device_count():
        torch.cuda.set_device(info.local_rank)
    torch.distributed.init_process_group("cpu:gloo,cuda:nccl" if cuda else "gloo", rank=info.rank,
                                         world_size=info.world_size, timeout=TIMEOUT)
    return info


def shutdown() -> None:
    """Leave the job (a no-op without one)."""
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def hydra_overrides(info: DistInfo, argv: list[str]) -> list[str]:
    """Extra Hydra command-line overrides for this rank: every rank in rank 0's run directory, and Hydra's own
    files (``.hydra/``, the job log) written by rank 0 only. A collective: every rank calls it with the same argv.

    Raises:
        ValueError: For Hydra multirun, which torchrun jobs do not support.
    """
    if not info.enabled:
        return []
    if any(arg in ("-m", "--multirun") for arg in argv):
        raise ValueError("Hydra multirun (-m) is not supported under torchrun: launch one job per configuration")
    extra = []
    if not any(arg.lstrip("+").startswith("hydra.run.dir=") for arg in argv):
        # Hydra resolves ${now:...} in each process, seconds apart: all ranks take rank 0's instant instead.
        from omegaconf import OmegaConf

        pattern = OmegaConf.to_container(OmegaConf.load(CONFIG_YAML), resolve=False)["hydra"]["run"]["dir"]
        stamp = info.broadcast_object(datetime.datetime.now())
        extra.append("hydra.run.dir=" + re.sub(r"\$\{now:([^}]*)\}", lambda m: stamp.strftime(m.group(1)), pattern))
    if not info.is_main:
        extra.append("hydra.output_subdir=null")
        if not any(arg.lstrip("+").startswith("hydra/job_logging=") for arg in argv):
            extra.append("hydra/job_logging=none")  # warnings still reach stderr (logging's last-resort handler)
    return extra


def silence_stdout(info: DistInfo) -> None:
    """Send the stdout of ranks > 0 to the null device: progress lines come from rank 0 (stderr stays)."""
    if not info.is_main:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (lives as long as the process)


def state_digest(*state_dicts: dict[str, torch.Tensor]) -> str:
    """SHA-256 of the names, dtypes, shapes and exact values of ``state_dicts`` (parameters in sync <=> equal)."""
    digest = hashlib.sha256()
    for state in state_dicts:
        for name, tensor in state.items():
            t = tensor.detach().cpu().contiguous()
            digest.update(f"{name}:{t.dtype}:{tuple(t.shape)};".encode())
            digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()
