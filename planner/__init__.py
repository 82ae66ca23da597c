"""Online Cartesian planner: paths, the ruckig time law and 2 ms reference sampling.

- ``path``, ``time_law``, ``planner``: the pure core (a path, a jerk-limited time law, the
  reference of each tick);
- ``csv_replay``: references replayed from a CSV file;
- ``config``: validation of a scenario's ``[path]``, ``[time_law]`` and ``[orientation]``;
- ``node``: the Zenoh shell, ``sas-planner``; ``examples/``: a planner written from
  ``docs/wire.md`` alone.

Layer: node. It imports the base (``sas_base``) only: never another node package
(``sas_service``, ``robot_sim``, ``monitor``) nor the application (``sas_stack``).
"""
