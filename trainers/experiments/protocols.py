"""Named benchmark protocols: what one cell of ``fgo-studio grid`` does, recorded with every number.

A protocol fixes everything a cell's number depends on except the task, the method and the
training seed: the demonstrations (per task from the task registry unless fixed), the
observations, the training length (epochs or optimiser steps) and batch, the network preset,
the periodic evaluations (``evals`` of them, at every ``1/evals`` of training), which one is
reported (``select``: the best, as the paper reports, or the last), and the episodes per
evaluation. Each cell's ``results.json`` stores the protocol's name and all of its fields.

Torch-free (``--help`` and the tables load it).

- ``paper``: the paper's protocol (appendix, "Implementation details" and §4.2): demonstrations
  per task from :data:`fgo_studio.sim.tasks.TASKS` (``TaskSpec.demos``), point clouds, the
  ``paper`` network preset, 3000 epochs at batch 512 (Robosuite/MimicGen), evaluated every 600
  epochs (every fifth of training), the best checkpoint's success over 50 episodes, training
  seeds 0, 1, 2. Sized for a GPU.
- ``cpu``: a reduced budget for a 2-core CPU: the same demonstrations and point clouds,
  ``cpu-small`` network, 6000 optimiser steps at batch 64, three periodic evaluations (every
  third of training), the best of them, 50 episodes.
- ``cpu-last``: the budget of the README's three-seed point-cloud Can table (the notebook's
  ``experiment smoothness --obs pointcloud --drop-static --train-steps 6000``): ``cpu``'s
  training, clouds without static geometry, one evaluation of the last checkpoint (step 6000),
  50 episodes, success at the first step it holds. Its DP3 and FGO rows can be set beside that
  table's; a third of ``cpu``'s evaluation cost.
- ``smoke``: a tiny grid for tests and a first try: 2 low-dim demonstrations, a tiny network,
  40 steps at batch 4, two evaluations of 2 episodes capped at 16 control steps.

Success rule: ``paper`` and ``cpu`` count an episode as a success once the task's check has
held 11 consecutive control steps (robosuite's ``task_completion_hold_count`` as the authors' code
uses it, ``fgo_studio.sim.rollout.PAPER_SUCCESS_HOLD``); ``smoke`` at the first step it holds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from fgo_studio.errors import ConfigError

PAPER_SUCCESS_HOLD = 11
"""Mirror of ``fgo_studio.sim.rollout.PAPER_SUCCESS_HOLD`` (that module imports numpy; this one stays light)."""


@dataclass(frozen=True)
class Protocol:
    """Everything one cell does beyond (task, method, seed). Units: steps are optimiser steps,
    episodes are simulator episodes, ``max_steps`` control steps (20 Hz)."""

    name: str
    description: str
    obs: Literal["lowdim", "pointcloud"] = "pointcloud"
    demos: int | None = None
    """Demonstrations per task; None = the task registry's ``TaskSpec.demos`` (the paper's)."""
    drop_static: bool = False
    """Point clouds without the static geometry (table, bins, the robot's mount): the points fall on
    what moves, as ``--drop-static`` of ``generate`` and ``experiment smoothness``."""
    noise: Literal["human", "none"] = "human"
    """Noise model of the scripted demonstrations (``fgo_studio.data.generate``)."""
    data_seed: int | None = 0
    """Seed of the demonstrations: one dataset per task shared by every method and training seed,
    as the paper trains its three seeds on the same demonstrations; None = the training seed."""
    epochs: int | None = None
    """Training length in epochs over the training windows (the paper: 3000); exclusive with ``steps``."""
    steps: int | None = None
    """Training length in optimiser steps; exclusive with ``epochs``."""
    batch_size: int = 64
    preset: Literal["cpu-small", "paper"] = "cpu-small"
    evals: int = 1
    """Periodic evaluations: checkpoints at every ``1/evals`` of training, the last at the end."""
    select: Literal["best", "last"] = "best"
    """Which evaluation a cell reports: the best success (ties: the later step) or the last."""
    episodes: int = 50
    """Episodes per evaluation; episode i of training seed s uses seed s + i (the same for every method)."""
    max_steps: int | None = None
    """Cap on control steps per episode (None = the task's episode length)."""
    success_hold: int = 1
    """Consecutive control steps the task's success check must hold for an episode to succeed
    (``EvalConfig.success_hold``); the paper's 11 is ``fgo_studio.sim.rollout.PAPER_SUCCESS_HOLD``."""
    down_dims: tuple[int, ...] | None = None
    """Override the preset's U-Net widths (the smoke protocol's tiny network)."""
    num_inference_steps: int | None = None
    """Override the DDIM inference steps (default 10)."""
    val_every_fraction: int = 20
    """Validation losses per training (``val_every = steps // val_every_fraction``)."""

    def __post_init__(self) -> None:
        if (self.epochs is None) == (self.steps is None):
            raise ConfigError(f"protocol {self.name!r}: give exactly one of epochs and steps, got {self.epochs=} {self.steps=}")
        if self.drop_static and self.obs != "pointcloud":
            raise ConfigError(f"protocol {self.name!r}: drop_static changes point clouds; it needs obs='pointcloud', got {self.obs!r}")
        for k in ("epochs", "steps", "demos", "max_steps"):
            v = getattr(self, k)
            if v is not None and v < 1:
                raise ConfigError(f"protocol {self.name!r}: {k} must be >= 1, got {v}")
        for k in ("batch_size", "evals", "episodes", "val_every_fraction", "success_hold"):
            if getattr(self, k) < 1:
                raise ConfigError(f"protocol {self.name!r}: {k} must be >= 1, got {getattr(self, k)}")

    def demos_for(self, task: str) -> int:
        """Demonstrations of ``task`` under this protocol (the registry's when ``demos`` is None)."""
        from fgo_studio.sim.tasks import get_task

        return int(self.demos if self.demos is not None else get_task(task).demos)

    def train_steps(self, batches_per_epoch: int) -> int:
        """Optimiser steps of one training, given the dataset's batches per epoch."""
        return int(self.steps if self.steps is not None else self.epochs * max(1, batches_per_epoch))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def eval_steps(train_steps: int, evals: int) -> list[int]:
    """Training steps evaluated: every ``train_steps // evals`` (the checkpoint interval) and the last.

    >>> eval_steps(6000, 3), eval_steps(300, 2), eval_steps(5, 1), eval_steps(2, 5)
    ([2000, 4000, 6000], [150, 300], [5], [1, 2])
    """
    every = max(1, train_steps // evals)
    return sorted({*(every * k for k in range(1, evals) if every * k < train_steps), train_steps})


PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (
    Protocol("paper", "The paper's protocol: the registry's demonstrations per task, point clouds, paper network, "
             "3000 epochs at batch 512, evaluated every 600 epochs, best checkpoint, 50 episodes, 11-step success hold.",
             obs="pointcloud", epochs=3000, batch_size=512, preset="paper", evals=5, select="best", episodes=50,
             success_hold=PAPER_SUCCESS_HOLD),
    Protocol("cpu", "A 2-core CPU budget: the registry's demonstrations per task, point clouds, cpu-small network, "
             "6000 steps at batch 64, three periodic evaluations, best checkpoint, 50 episodes, 11-step success hold.",
             obs="pointcloud", steps=6000, batch_size=64, preset="cpu-small", evals=3, select="best", episodes=50,
             success_hold=PAPER_SUCCESS_HOLD),
    Protocol("cpu-last", "The README's three-seed Can table on a 2-core CPU: the registry's demonstrations, point clouds "
             "without static geometry, cpu-small network, 6000 steps at batch 64, one evaluation of the last checkpoint, "
             "50 episodes, success at the first step it holds.",
             obs="pointcloud", drop_static=True, steps=6000, batch_size=64, preset="cpu-small", evals=1, select="last",
             episodes=50, success_hold=1),
    Protocol("smoke", "A tiny grid for tests: 2 low-dim demonstrations, a tiny network, 40 steps at batch 4, "
             "two evaluations of 2 episodes capped at 16 control steps, best checkpoint.",
             obs="lowdim", demos=2, steps=40, batch_size=4, preset="cpu-small", evals=2, select="best", episodes=2,
             max_steps=16, down_dims=(16, 32), num_inference_steps=2, val_every_fraction=3),
)}
"""The named protocols, by name."""

PAPER_SEEDS = (0, 1, 2)
"""Training seeds of the paper's tables."""


def protocol_names() -> tuple[str, ...]:
    return tuple(PROTOCOLS)


def registered_protocols() -> Any:
    """``Literal[<every protocol name>]`` for tyro."""
    return Literal[protocol_names()]


def get_protocol(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ConfigError(f"unknown protocol {name!r}; expected one of {', '.join(PROTOCOLS)}") from None
