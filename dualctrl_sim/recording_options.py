"""What goes into a Rerun recording, and the ``--tree-steps`` choice of the steps whose
tree is drawn: kept apart from ``record`` so that checking a command's options before its
work does not import Rerun."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class RecordingOptions:
    """What goes into a recording beyond the always-logged series.

    ``tree_steps``: the steps whose whole search tree is drawn as a graph (tree planners
    only); ``tree_graph_max_nodes`` caps each graph (the most-visited nodes are kept, with
    their ancestors) so the viewer stays responsive; ``confidence`` is the probability mass
    of the drawn position ellipse.
    """

    tree_steps: frozenset[int] = field(default_factory=frozenset)
    tree_graph_max_nodes: int = 300
    confidence: float = 0.95

    def __post_init__(self) -> None:
        if self.tree_graph_max_nodes < 1:
            raise ValueError("tree_graph_max_nodes must be at least 1")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")


def parse_tree_steps(text: str, steps: int) -> frozenset[int]:
    """``"0,10,20"`` (those steps), ``"every:N"`` (every Nth from 0) or ``"none"``."""
    text = text.strip()
    if text in ("", "none"):
        return frozenset()
    if text.startswith("every:"):
        try:
            stride = int(text[len("every:") :])
        except ValueError:
            raise ValueError(f"--tree-steps: bad stride in {text!r}") from None
        if stride < 1:
            raise ValueError(f"--tree-steps: stride must be at least 1, got {stride}")
        return frozenset(range(0, steps, stride))
    try:
        chosen = frozenset(int(part) for part in text.split(","))
    except ValueError:
        raise ValueError(
            f"--tree-steps: expected 0,10,20 or every:N or none, got {text!r}"
        ) from None
    bad = sorted(k for k in chosen if not 0 <= k < steps)
    if bad:
        raise ValueError(f"--tree-steps: step {bad[0]} is outside 0..{steps - 1}")
    return chosen
