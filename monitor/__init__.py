"""Rerun monitor of the stack: live views and violation alarms.

- ``alarms``: the alarm logic, as pure state machines;
- ``recorder``: batched Rerun logging and the blueprint;
- ``replay``, ``plot``: a recorded run rebuilt offline, and PNGs in the paper's style;
- ``node``: the Zenoh shell, ``sas-monitor`` (it only listens).

Layer: node. It imports the base (``sas_base``) only: never another node package
(``planner``, ``sas_service``, ``robot_sim``) nor the application (``sas_stack``).
"""
