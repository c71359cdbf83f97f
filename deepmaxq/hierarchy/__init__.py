"""Task graphs for MAXQ: write a domain's hierarchy once, every learner and mode uses it."""

from deepmaxq.hierarchy.graph import Child, Hierarchy, Node, Primitive, Slot, Task

__all__ = ["Child", "Hierarchy", "Node", "Primitive", "Slot", "Task"]
