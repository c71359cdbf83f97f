"""The ``neural:`` section of a run config: :class:`NeuralConfig`, kept free of torch so a
config can be checked (``deepmaxq.experiments.checks.check_config``) without loading it."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from typing import Any, Mapping

from deepmaxq.errors import ConfigError


@dataclass
class NeuralConfig:
    """Hyperparameters of the neural mode (the ``neural:`` section of a config).

    The defaults were chosen on Taxi-v4 (gamma = 1, epsilon per node ``(1.0, 0.05, 100)``);
    the measurements behind them are in ``docs/results.md``.
    """

    # ---- model
    hidden: tuple[int, ...] = (64,)
    """Hidden widths of each Q node's MLP (C and C~ outputs). ``()`` = a linear layer: over
    the one-hot of a single variable that is a table, whose untried keys stay exactly at
    ``output_init`` (``configs/trash_coop_neural.yaml`` uses it: trash's Nav sees the cell
    alone, so its Q nodes become exact tables)."""
    features: str = "factored"
    """How derived features (a domain without a ``features`` function) encode a Q node's key:
    ``factored`` -- a one-hot block per component, the context beside them (additive under a
    linear layer); ``crossed`` -- one one-hot of the whole key and context
    (:class:`~deepmaxq.values.features.Crossed`): under a linear layer an exact table, widths
    the product of the cardinalities."""
    leaf_hidden: tuple[int, ...] | None = ()
    """Hidden widths of each primitive's MLP for V(a, s); None = same as ``hidden``.
    Default linear: V(a, s) is an expected one-step reward over a small abstracted key."""
    activation: str = "tanh"
    """Hidden-layer nonlinearity: ``tanh`` or ``relu``. See ``bias`` for why tanh."""
    bias: bool = False
    """Biases in every layer. Default off, with tanh: over one-hot features the hidden
    vectors of two keys with no component in common are then uncorrelated (tanh is odd, and
    no bias is shared), so a key the network has never been trained on keeps an output near
    its init 0 -- optimistic, like the table's unvisited entries, so the greedy policy
    still tries it. With ReLU or biases an untried key inherits the average of the trained
    ones (what that did on Taxi: ``docs/results.md``)."""
    output_init: float | None = 0.0
    """Every network starts out constant at this value (last layer W = 0, b = value; without
    biases, W = value) -- 0 is the tabular init (optimistic for negative rewards).
    None: PyTorch's default init for the last layer too."""
    dtype: str = "float32"
    """``float32`` or ``float64`` (the equivalence test uses float64)."""
    batched: bool = True
    """All Q nodes' MLPs as one stacked ensemble evaluated in one batched pass (True), or a
    Python loop over separate per-node networks and per-task updates (False; same maths)."""
    # ---- optimisation
    optimizer: str = "adam"
    """``adam`` or ``sgd`` (plain SGD, no momentum)."""
    lr: float | None = 2e-3
    """Learning rate; None = the learner's tabular ``alpha``."""
    lr_end: float | None = None
    """Anneal the learning rate linearly to this value over ``lr_decay_steps`` gradient
    steps (then keep it); None = constant. Late in training this damps the noise that makes
    a greedy policy flip between near-equal moves."""
    lr_decay_steps: int = 10_000
    """Gradient steps of the linear learning-rate anneal."""
    loss: str = "huber"
    """``huber`` (smooth L1 with ``huber_delta``) or ``mse`` (``0.5 (y - pred)^2``)."""
    huber_delta: float = 1.0
    """Huber threshold."""
    max_grad_norm: float | None = None
    """Clip each Q node's / primitive's gradient norm separately; None = no clipping."""
    # ---- replay and schedule
    replay: bool = True
    """Learn from replay buffers (True) or online: each transition once, in order, at the
    moment the tabular learner would update (False; ``batch_size`` is then 1)."""
    buffer_size: int = 50_000
    """Capacity of each task's replay buffer and of the primitive buffer (transitions)."""
    batch_size: int = 64
    """Minibatch drawn (uniformly, with replacement) from *each* buffer per gradient step."""
    learning_starts: int = 500
    """Primitive steps before the first gradient step."""
    train_every: int = 1
    """Primitive steps between gradient steps: the cost knob (the trash and AGV neural
    configs use 4 and 8)."""
    updates_per_step: int = 1
    """Gradient steps each time training is due."""
    target_every: int = 100
    """Gradient steps between target-network updates; 0 = no target networks (targets from
    the online networks)."""
    tau: float = 1.0
    """Target update ``theta' <- tau theta + (1 - tau) theta'``: 1.0 = hard copy, < 1 = soft."""
    all_states: bool = True
    """All-states updating: a completed child execution yields one sample per state it
    visited (Dietterich's MAXQ-Q), not only for the state it started in."""
    # ---- process
    num_threads: int | None = 1
    """torch intra-op threads inside the learner's own torch work (its gradient steps and
    their targets): set on entry and put back on exit, so the rest of the process keeps its
    own setting. The per-node networks are tiny: one thread is fastest, and on a busy
    machine several threads spin-wait on each other. None = use the process's setting."""
    device: str = "cpu"
    """Where the networks, the replay storage, the key banks, the view table and the target
    cache live: ``cpu``, ``cuda`` (or ``cuda:N``) or ``auto`` (``cuda`` where a CUDA device is
    available, else ``cpu``). Acting reads host copies of the weights (one copy per change)."""
    compile: bool = False
    """Run the differentiable part of the loss through ``torch.compile`` (static shapes once
    every buffer has samples; the first steps pay the compilation, ~15 s on a CPU)."""

    def validate(self) -> None:
        """Raise :class:`ConfigError` (one line naming the key) on a bad value."""
        neural_config(asdict(self))

    def _check(self) -> None:
        """The ranges and choices of a well-typed config (:func:`neural_config` checks the types)."""
        def bad(key: str, msg: str):
            raise ConfigError(f"config key 'neural.{key}': {msg} (got {getattr(self, key)!r})")

        for f in fields(self):  # NaN passes every comparison below, and inf is no setting either
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                bad(f.name, "must be finite")
        for key, allowed in (("activation", ("relu", "tanh")), ("features", ("factored", "crossed")),
                             ("dtype", ("float32", "float64")), ("optimizer", ("adam", "sgd")), ("loss", ("huber", "mse"))):
            if getattr(self, key) not in allowed:
                bad(key, f"must be {' or '.join(allowed)}")
        for key in ("buffer_size", "batch_size", "train_every", "updates_per_step", "lr_decay_steps"):
            if getattr(self, key) < 1:
                bad(key, "must be >= 1")
        for key in ("learning_starts", "target_every"):
            if getattr(self, key) < 0:
                bad(key, "must be >= 0")
        if not 0.0 < self.tau <= 1.0:
            bad("tau", "must be in (0, 1]")
        for key in ("lr", "lr_end", "max_grad_norm", "huber_delta", "num_threads"):
            v = getattr(self, key)
            if v is not None and v <= 0:
                bad(key, "must be > 0" + (" or null" if key != "huber_delta" else ""))
        if self.device not in ("auto", "cpu", "cuda") and not self.device.startswith("cuda:"):
            bad("device", "must be auto, cpu or cuda (cuda:N)")
        for key in ("hidden", "leaf_hidden"):
            if any(w < 1 for w in getattr(self, key) or ()):
                bad(key, "widths must be >= 1")


@lru_cache(maxsize=1)
def _adapter():
    """pydantic's validator of :class:`NeuralConfig`, built once (every backend checks its config)."""
    from pydantic import TypeAdapter

    return TypeAdapter(NeuralConfig)


def neural_config(neural: NeuralConfig | Mapping[str, Any] | None, **defaults) -> NeuralConfig:
    """A checked :class:`NeuralConfig` from a config section (``dict``; unknown keys are an
    error) or an instance; ``defaults`` fill keys the section does not set. Values are checked
    as the learner section's are: a count takes an integral number (``1e4`` in a config file,
    ``32.0``) but not ``2.5``; the error names the key."""
    from pydantic import ValidationError

    raw = dict(defaults)
    raw.update(asdict(neural) if isinstance(neural, NeuralConfig) else dict(neural or {}))
    names = {f.name for f in fields(NeuralConfig)}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ConfigError(f"unknown config key 'neural.{unknown[0]}' (known: {', '.join(sorted(names))})")
    try:
        cfg = _adapter().validate_python(raw)
    except ValidationError as e:
        err = e.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        msg = "must be a list of layer widths, e.g. [64] ([] for linear)" if key in ("hidden", "leaf_hidden") else err["msg"]
        raise ConfigError(f"config key 'neural.{key}': {msg} (got {err.get('input')!r})") from None
    cfg._check()
    return cfg


def resolve_device(device: str) -> str:
    """``NeuralConfig.device`` as a torch device string: ``auto`` is ``cuda`` where a CUDA
    device is available, else ``cpu``; ``cuda`` without one is a :class:`ConfigError`."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"neural.device={device}: no CUDA device is available (use cpu or auto)")
    return device
