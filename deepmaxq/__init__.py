"""deepmaxq: hierarchical multi-agent reinforcement learning with the MAXQ value-function decomposition.

Everything public is importable from here (``from deepmaxq import Task, MaxQQ, maxq_team``);
``docs/api.md`` lists it by task. Names are imported on first use, so ``import deepmaxq``
loads neither torch nor the experiments layer until a torch-backed name is asked for.
The environments live in ``deepmaxq.envs`` (``deepmaxq.envs.agv``, ``.trash``, ``.taxi``).
"""

import importlib

__version__ = "0.1.0"

# public name -> the module that defines it
_EXPORTS = {
    # define a hierarchy
    **dict.fromkeys(("Task", "Primitive", "Child", "Claim", "Hierarchy", "Node", "Slot"), "deepmaxq.hierarchy.graph"),
    # domains: a user's env under every tool
    **dict.fromkeys(("Domain", "register_domain", "get_domain", "evaluate_episodes", "trace_episode", "EVAL_SEED"),
                    "deepmaxq.domain"),
    # learners
    "Learner": "deepmaxq.learners.base",
    **dict.fromkeys(("MaxQQ", "EpsilonSchedule"), "deepmaxq.learners.maxq"),
    **dict.fromkeys(("NeuralMaxQ", "build_neural_maxq"), "deepmaxq.learners.neural_maxq"),
    "NeuralConfig": "deepmaxq.learners.neural_config",
    **dict.fromkeys(("FeatureMap", "factored_one_hot", "infer_factored", "exact_one_hot", "traced_one_hot",
                     "joint_context_encoders", "derived_features", "check_joint_features"), "deepmaxq.values.features"),
    "FlatQ": "deepmaxq.learners.flat_q",
    # teams
    **dict.fromkeys(("Team", "maxq_team"), "deepmaxq.learners.multi"),
    # exact solver
    **dict.fromkeys(("solve", "value_iteration", "ExactSolution"), "deepmaxq.exact.solver"),
    # experiments layer
    **dict.fromkeys(("train", "resume", "load", "evaluate", "trace", "build_agent"), "deepmaxq.experiments.run"),
    **dict.fromkeys(
        ("RunConfig", "EnvConfig", "LearnerConfig", "MaxQConfig", "CoopConfig", "SelfishConfig", "FlatQConfig",
         "RuleConfig", "EpsilonConfig", "BudgetConfig", "EvalConfig", "LoggerConfig", "CheckpointConfig", "load_config",
         "load_yaml"),
        "deepmaxq.experiments.config",
    ),
    **dict.fromkeys(("sweep", "SweepError"), "deepmaxq.experiments.sweep"),
    "compare": "deepmaxq.experiments.compare",
    # errors
    **dict.fromkeys(
        ("DeepMaxQError", "HierarchyError", "ConfigError", "RunDirError", "CheckpointError", "EnvError",
         "DivergenceError"),
        "deepmaxq.errors",
    ),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'deepmaxq' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
