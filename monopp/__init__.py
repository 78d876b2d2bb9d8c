"""monopp: metric-scaled self-supervised monocular depth via planar parallax (MonoPP)."""

__version__ = "0.1.0"
