"""Ready-made scenarios built on the reach engine (intersection, indoor maps, gradient learning)."""
