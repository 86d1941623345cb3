"""The constraint manifold in both representations, ambient metrics, and the geometry they induce."""
