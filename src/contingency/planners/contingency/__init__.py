"""The contingency optimiser: a two-hypothesis trajectory tree solved by CasADi ``Opti`` + Ipopt (MUMPS).

Tree (horizon N steps of ``dt``): one trajectory per hypothesis g over the whole horizon, all starting
at the measured robot state. Non-anticipativity is built in: branch g's controls are
``U_g[k] = U_0[k] + (1 - m_k) D_g[k]`` with the parameter mask ``m_k = 1`` for ``k < k_b``, so every
branch applies *exactly* the same first k_b controls (and reaches the same shared states); ``D_g`` has
a small penalty ``m_k |D_g[k]|^2`` so that it stays well-posed where it is masked out. Because the mask
is a parameter, the NLP is built ONCE per configuration and every branch time k_b in 1..N (incl. the
whole horizon = safeguard-all) only fills parameters.

Trees of three or more hypotheses use the "compact" form (``ContingencyConfig.tree_form``, "auto"; the
form above is "offset", kept for two hypotheses, whose README tables were measured with it): branch
controls ``U_g = m_k U_0 + (1 - m_k) V_g`` (exactly U_0 where shared, exactly V_g after), so the control
bounds are simple bounds on U_0 and V_g instead of general rows, the penalty ``m_k |V_g - U_0|^2`` keeps
V_g defined where masked, every branch's collision rows use its own states (its copy of the shared
states included) and its road limits are not relaxed. After the solve the copies, which agree with
branch 0's shared states up to the dynamics' residuals, are replaced by branch 0's, and every
constraint is re-evaluated on that tree (accepted only within 1e-6): the shared segment is one
trajectory, bit-identical in every branch, that clears every hypothesis. Same optimum as the offset
form (within 1e-4 on the tests' problems), a smaller KKT system (no coupling rows between branches),
solved without second-order corrections, constraint tolerance 2e-7 and, warm-started, Ipopt's LOQO mu oracle.

Constraints, for k = 1..N (the state at k = 0 is measured):
- dynamics: highway-env's kinematic bicycle (:mod:`contingency.road.bicycle`), ``substeps`` Euler frames per
  planner step, so a plan executes in the simulator exactly as predicted;
- 0 <= v <= v_max, a_min <= a <= a_max, |delta| <= steer_max for every branch;
- road limits: lateral offset from the robot's route centre line |e| <= lane/2 - width/2 (one
  constraint per branch, relaxed by a big constant on the duplicated shared states of g >= 1);
- collision against hypothesis h at step k: the robot state of branch ``sel(k, h) = 0 if k <= k_b else h``
  (shared states are branch 0's) keeps each of its 3 footprint discs (r = 1.30 m, covering the 5 x 2 m
  car) ``r + r_c + margin + margin_rate t_k`` from the segment of the capsule (half-length 2 m, radius
  r_c = 1.118 m) that covers the predicted human car ``P_h[k]`` (0.5 m + 0.1 m/s: predictions get worse
  with lead time): 3 smooth-almost-everywhere constraints per step and hypothesis instead of 9 disc
  pairs (``collision="pairs"``); so the shared segment avoids every hypothesis, branch g only g.
Cost: ``sum_g w_g J(X_g, U_g)`` with ``w_g = (b_g + eps) / (1 + K eps)``; the shared part of J is thus
counted once. J = lateral offset^2 + (v - v_ref)^2 + comfort (a^2, delta^2, rate of change of a and
delta, the first against the previously applied control) - progress along the route at the end.

Prediction: by default :class:`~contingency.human.prediction.RouteFollowingPredictor` (constant speed along
each hypothesis' lane centre, pure pursuit from the observed pose), because it costs 0.5 ms per replan
and is what the ``highway`` Dubins human does when it holds its lane's turn rate (speed / 13 m).
``prediction="boltzmann"`` (registry) or ``predictor=BoltzmannDubinsPredictor(model)`` plans against
``reach``'s own Boltzmann model (most likely action per goal); that is the same model the simulated
human samples from, but it costs 9 ms per replan on an idle core (60 likelihood evaluations; more
than the median solve itself), and its modal left turn cuts the corner by up to 3.5 m (away from the
robot's path).

Hypotheses whose belief is below ``prune_belief`` (1e-2) are ruled out: the tree is then built over
the others only (with two hypotheses: a single trajectory, about 3x cheaper; each subset's NLP is
also built once and cached). Collision constraints carry a slack with an exact L1 penalty (Ipopt then
always has a feasible point and recognises infeasible problems in few iterations); any slack above
1e-6 m^2 counts as a failure. Warm start: the previous solution and its multipliers shifted by the
elapsed steps (Ipopt ``warm_start_init_point``, mu_init 1e-3, adaptive mu); cold start: the best of a
few constant-acceleration speed profiles along the route that clears the predictions.

Failure handling (never raises on solver failure): if Ipopt fails, the problem is infeasible (the
solve needed collision slack), or the start is already in collision with a prediction, the planner
applies the next control of the last successful plan's shared segment (safe for every hypothesis by
construction) while it lasts, else brakes (a = max(a_min, -v / dt), steering held).
``diagnostics.fallback`` records which ("shared-segment" or "brake") and ``success`` is False.
"""

from __future__ import annotations

from contingency.planners.contingency.config import ContingencyConfig, CostWeights
from contingency.planners.contingency.nlp import _BIG, _CONSTRAINT_TOL, _NLP_CACHE, CASADI_OPS, _nlp_for, _TreeNLP
from contingency.planners.contingency.planner import ContingencyPlanner, _LastPlan

__all__ = ["ContingencyConfig", "CostWeights", "ContingencyPlanner"]
