"""One closed-loop episode: planner vs simulated human in the highway-env world, belief learnt online.

Modules: :mod:`~contingency.episode.config` (:class:`EpisodeConfig`), :mod:`~contingency.episode.run`
(:func:`run_episode`), :mod:`~contingency.episode.record` (:class:`EpisodeRecord`), the rest below.

Per model step (``model.dt`` s, 0.1 s for the ``highway`` preset), in this order:
1. at the start of each control period (the planner's ``config.dt`` when it is a multiple of the model
   step, else every model step) the planner gets the robot state, the observed human history and the
   current belief, and returns the controls to hold for the period (an exception or a non-finite
   control is caught, recorded in ``planner_failures`` and replaced by the brake fallback: steering 0,
   the strongest braking that does not reverse);
2. the driver picks the human's action from the true goal (it may read the belief: the adversary does);
3. the world advances (``n_substeps`` highway-env frames); collisions are highway-env's ``crashed`` flag;
4. the robot observes the human's new state and updates its belief with ``model.learner`` (the very
   learner object ``reach`` analyses) through :class:`contingency.human.belief.BeliefTracker`: exactly
   today's ``learner.update`` with the inferred action when a model action explains the move (every
   driver sampled from the model), else the likelihood of the observed motion (drivers that move
   freely: ``idm``, ``late-decider``, ``lane-drift``; they return a pose, not an action).

Where the guarantee holds: ``inside_ut_share`` is the share of observed steps whose (nearest) model
action lies in ``U^t = {u : P(u | x, g_true) >= threshold}``; for the TTL branch-time policies
(``max-ttl``, ``adaptive-ttl``) ``branch_time_used_s`` is the branch time of the first planner call
(t = 0: the worst-case TTL from the start) and ``guarantee_held`` says whether the belief reached
``confidence`` on the true goal no later than that (None: no finite TTL, or the episode ended before
it without confidence).

Execution (``EpisodeConfig.execution``):
- ``"receding"`` (default): the closed loop above; the planner replans every control period with the
  current belief, so a branch that turns out wrong is simply re-planned away (no commitment).
- ``"commit"``: the contingency-plan protocol the paper evaluates (its planner planned once and each plan
  was evaluated against the true human). The planner is called ONCE, at t = 0; the robot executes the
  plan's shared segment exactly (``k_b`` controls of the planner's period), then, at the branch instant
  ``t_b = k_b * period``, takes the branch of the most likely hypothesis under the belief learnt by then
  (``argmax b``, the first hypothesis on an exact tie) and executes that branch open loop to the plan's
  end. The episode ends there (``end_reason="plan-end"``) unless it ended earlier. The belief is still
  learnt every step (it decides the branch and is recorded). Recorded: ``chosen_branch``,
  ``belief_at_branch`` (b("straight") at ``t_b``) and ``branch_taken_s`` (``t_b``). A plan whose shared
  segment is the whole horizon (safeguard-all) never branches (``chosen_branch=None``). A planner that
  returns no plan at t = 0 (failure or a plan-less planner) brakes for the whole episode.

Once the human enters its true goal's region (``model.human.in_goal``), the analysed model has ended:
the human then keeps its lane (the zero turn rate) and the belief is no longer updated (past the
goal the Q-functions describe nothing). The episode ends at a collision, when the robot passes its
goal (``stop_at_goal``), or at ``duration_s`` (``end_reason``: "collision", "goal", "duration", or
"plan-end" in commit mode).
Frame: highway-env intersection frame (x right, y down); m, s, rad.
"""
from contingency.episode.config import EpisodeConfig
from contingency.episode.record import EpisodeRecord

# run_episode lives in contingency.episode.run (importing it here would close an import cycle through the
# paper scene, which builds on EpisodeConfig)
__all__ = ["EpisodeConfig", "EpisodeRecord"]
