"""The human as the robot models it: the boundary to ``reach`` (:mod:`~contingency.human.model`), the belief
learnt online (:mod:`~contingency.human.belief`) and the predictions the planner uses
(:mod:`~contingency.human.prediction`)."""
