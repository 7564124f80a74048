"""The exact joint-space planner (thesis ch. 3): the fine grid's plan, cached."""
