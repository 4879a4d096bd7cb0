"""ccot: Counterfactual Chain-of-Thought for safe autonomous driving."""

__version__ = "0.1.0"
