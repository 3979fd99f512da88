"""The control schedule: the planner's period in model steps and the simulator frames per model step."""
from __future__ import annotations

import math
import numbers

__all__ = ["timing"]


def timing(planner, model_dt: float, n_substeps: int | None) -> tuple[int, int, bool]:
    """Control period (in model steps), simulator frames per model step, and whether the planner's own
    Euler frames coincide with the simulator's (then its plans execute exactly as predicted).

    The planner's period and frames come from ``planner.config.dt`` / ``.substeps`` when it has them.
    ``n_substeps=None`` picks the fewest frames per model step that also divide the planner's frame.
    """
    cfg = getattr(planner, "config", None)
    p_dt = getattr(cfg, "dt", None)
    p_sub = getattr(cfg, "substeps", None)
    period = 1
    if p_dt is not None:
        ok = not isinstance(p_dt, bool) and isinstance(p_dt, numbers.Real) and math.isfinite(p_dt) and p_dt > 0
        r = float(p_dt) / model_dt if ok else math.nan
        if not (ok and abs(r - round(r)) < 1e-9 and round(r) >= 1):
            raise ValueError(f"planner config.dt must be a positive multiple of the model step {model_dt:g} s "
                             f"(the planner replans every whole number of model steps), got {p_dt!r}")
        period = int(round(r))
        if p_sub is not None and (isinstance(p_sub, bool) or not isinstance(p_sub, numbers.Integral) or p_sub < 1):
            raise ValueError(f"planner config.substeps must be an integer >= 1, got {p_sub!r}")
    if n_substeps is not None:
        n = int(n_substeps)
    elif p_dt is None or p_sub is None:
        n = 2
    else:
        frame = float(p_dt) / int(p_sub)
        n = next((m for m in range(1, 21) if abs((f := frame / (model_dt / m)) - round(f)) < 1e-9), 2)
    exact = False
    if p_dt is not None and p_sub is not None:
        exact = abs(float(p_dt) / int(p_sub) - model_dt / n) < 1e-12 and abs(period * model_dt - float(p_dt)) < 1e-9
    return period, n, exact
