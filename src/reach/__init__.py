"""reach: time-to-learn analysis of robot models of humans that adapt online.

Discrete-time Hamilton-Jacobi reachability on a grid over the joint state z = [x_H, estimate]:
what can a robot that learns online learn about a human, and how fast (best/worst-case TTL)?
This package knows nothing of driving simulators or optimisers.
"""
from .numba_cache import choose_numba_cache

choose_numba_cache()  # before any numba kernel is compiled (a read-only install needs another cache folder)

from .bounds import TTLBounds, ttl_bounds
from .exact import ExactStats, FrontierBudgetExceeded, exact_ttl, exact_ttl_steps
from .forward import ForwardReach, forward_reachable
from .occupancy import Occupancy, forward_occupancy
from .grid import Axis, Grid
from .learners import BayesLearner, FunctionLearner, Learner
from .query import (AllControls, BallTarget, BeliefTarget, ControlSet, FunctionTarget, LikelyControls,
                    MaskControls, Query, Target)
from .solve import Solution, SolveStats, Trajectory, Transitions, build_transitions, conservative_ttl, solve
from .system import JointSystem
from .margin import MarginSolution, solve_margin
from .validate import Validation, validate

__all__ = [
    "Axis", "Grid", "BayesLearner", "FunctionLearner", "Learner", "JointSystem",
    "Target", "BeliefTarget", "BallTarget", "FunctionTarget", "ControlSet", "AllControls", "LikelyControls",
    "MaskControls", "Query", "solve", "Solution", "SolveStats", "Trajectory", "Transitions",
    "build_transitions", "conservative_ttl", "forward_reachable", "ForwardReach", "forward_occupancy", "Occupancy",
    "exact_ttl", "exact_ttl_steps", "ttl_bounds", "TTLBounds", "ExactStats", "FrontierBudgetExceeded", "solve_margin", "MarginSolution", "validate", "Validation",
]
__version__ = "0.1.0"
