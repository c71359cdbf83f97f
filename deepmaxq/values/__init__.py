"""Value stores behind one interface -- ``completion(node, slot, key)``,
``completion_tilde(node, slot, key)``, ``leaf(node, key)``, ``num_values()``,
``state_dict()`` / ``load_state_dict()`` -- so a learner does not know which it has:

* :class:`TabularValues` (``deepmaxq.values.tabular``): dicts over abstracted keys;
* :class:`NeuralValues` (``deepmaxq.values.neural``): per-Q-node MLPs over encoded keys,
  with batched graph evaluation; encoders in ``deepmaxq.values.features``.

The neural names are imported lazily, so that the tabular mode does not import torch.
"""

from deepmaxq.values.tabular import TabularValues

_NEURAL = {"NeuralValues", "StackedMLP", "LoopMLP"}
_FEATURES = {
    "Encoder", "OneHot", "KeyIndex", "Values", "Counts", "Joint", "FeatureMap", "factored_one_hot", "exact_one_hot",
    "infer_factored", "enumerate_keys", "context_vocab", "traced_one_hot", "traced_cardinalities",
    "joint_context_encoders", "subtask_vocab",
}

__all__ = ["TabularValues", *sorted(_NEURAL), *sorted(_FEATURES)]


def __getattr__(name: str):
    if name in _NEURAL:
        from deepmaxq.values import neural

        return getattr(neural, name)
    if name in _FEATURES:
        from deepmaxq.values import features

        return getattr(features, name)
    raise AttributeError(f"module 'deepmaxq.values' has no attribute {name!r}")
