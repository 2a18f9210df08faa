"""A crowding reward term (``rewards``) and a wall-guard fallback planner (``planners``)."""
