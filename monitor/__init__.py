"""Rerun monitor of the stack: live views and violation alarms.

- ``recording/``: what it records and judges without Zenoh: the layout and blueprint, the
  recorder, alarms (pure state machines), the executed commands, replay and plots;
- ``live/``: the Zenoh node: subscriptions and worker, the terminal, the live viewer;
- ``node``: ``sas-monitor``'s ``main()`` (it only listens).

Layer: node. It imports the base (``sas_base``) only: never another node package
(``planner``, ``sas_service``, ``robot_sim``) nor the application (``sas_stack``).
"""
