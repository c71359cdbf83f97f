"""Task graphs for MAXQ: write a domain's hierarchy once, every learner and mode uses it."""

from deepmaxq.hierarchy.graph import Child, Claim, Hierarchy, Node, Primitive, Slot, Task

__all__ = ["Child", "Claim", "Hierarchy", "Node", "Primitive", "Slot", "Task"]
