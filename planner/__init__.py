"""Online Cartesian planner: paths, the ruckig time law and 2 ms reference sampling."""
