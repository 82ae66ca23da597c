"""The tools around a run: bus echo/topics/switch, export, view, check-planner, config reference."""
