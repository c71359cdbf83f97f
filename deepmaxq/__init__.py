"""deepmaxq: hierarchical multi-agent reinforcement learning with the MAXQ value-function decomposition."""

__version__ = "0.1.0"


def load(run_dir):
    """The trained agent of a run directory, greedy, with ``reset()`` / ``act(obs)`` (and
    ``value`` / ``completion`` when tabular). See :func:`deepmaxq.experiments.run.load`."""
    from deepmaxq.experiments.run import load as _load

    return _load(run_dir)


def train(config, out=None, progress=None):
    """Train the learner a :class:`~deepmaxq.experiments.config.RunConfig` names; returns the
    summary. See :func:`deepmaxq.experiments.run.train`."""
    from deepmaxq.experiments.run import train as _train

    return _train(config, out, progress)


def resume(run_dir, progress=None):
    """Continue a stopped run from its newest valid checkpoint; returns the summary (equal to
    that of the run never stopped). See :func:`deepmaxq.experiments.run.resume`."""
    from deepmaxq.experiments.run import resume as _resume

    return _resume(run_dir, progress)
