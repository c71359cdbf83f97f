"""The exceptions deepmaxq raises on bad input: one small hierarchy, one clear message each.

The CLI turns any :class:`DeepMaxQError` into one line on stderr and exit code 2.
"""


class DeepMaxQError(Exception):
    """Base class of every error deepmaxq raises on purpose."""


class HierarchyError(DeepMaxQError, ValueError):
    """A task graph that is not a valid MAXQ hierarchy (cycle, undefined child, ...)."""


class ConfigError(DeepMaxQError, ValueError):
    """A config file or override that does not match the schema."""


class RunDirError(DeepMaxQError):
    """A directory that is not a deepmaxq run, or one that cannot be read."""


class CheckpointError(DeepMaxQError):
    """A checkpoint that is missing, truncated or corrupt."""


class EnvError(DeepMaxQError, ValueError):
    """An illegal action or an impossible environment configuration."""


class DivergenceError(DeepMaxQError):
    """Training produced a non-finite (NaN / inf) loss; the run stopped at its last good checkpoint."""
