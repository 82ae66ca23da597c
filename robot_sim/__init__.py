"""PyBullet emulation of the Smart SiX and its controller (the link's clock master).

- ``emulator``: the arm in PyBullet and its computed-torque servo loop;
- ``controller``: the controller's deadline logic, and its command checks (the base's
  ``sas_base.checks``, which every runner shares);
- ``node``: the Zenoh shell, ``sas-robot-sim``.

Layer: node. It imports the base (``sas_base``) only: never another node package
(``planner``, ``sas_service``, ``monitor``) nor the application (``sas_stack``), so the
emulator runs alone on another host with the base only.
"""
