"""Sampling-based planning on the constraint manifold under induced metrics."""
