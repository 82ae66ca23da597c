"""PyBullet emulation of the Smart SiX and its controller (the link's clock master).

- ``core/``: the emulated robot without Zenoh: ``emulator`` (the arm in PyBullet and its
  computed-torque servo loop), ``controller`` (the deadline policy and the command checks, the
  base's ``sas_base.checks``, which every runner shares), ``departures`` (commands planned
  before a miss);
- ``shell/``: the Zenoh node: the tick loop, the command and state links, the operator's
  controls;
- ``node``: ``sas-robot-sim``'s ``main()``.

Layer: node. It imports the base (``sas_base``) only: never another node package
(``planner``, ``sas_service``, ``monitor``) nor the application (``sas_stack``), so the
emulator runs alone on another host with the base only.
"""
