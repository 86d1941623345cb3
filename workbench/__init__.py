"""Induced-metric planning workbench: constrained motion planning under induced Riemannian metrics."""

__version__ = "0.1.0"
