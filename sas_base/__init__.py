"""The base layer of the stack: what every node and the application share.

- ``wire``: the wire contract (keys, binary layouts, JSON control messages, versions);
- ``messages``: typed, immutable messages (references, joint commands);
- ``kinematics``, ``rotations``, ``joint_bounds``: the robot model (URDF on pinocchio, the
  closed-form IK and its branches, joint ranges) and the bound sets;
- ``checks``: the controller's checks of a joint command, the same for every runner;
- ``config``: reading the TOML files of ``config/`` and routing a scenario's sections to the
  package that validates each (``planner.config``, ``sas_service.core.config``);
- ``node``: helpers every Zenoh process uses (arguments, sessions, signals, exit codes);
- ``stats``, ``trace``: percentiles, and the trace CSV format.

Layer: base. It imports no node package (``planner``, ``sas_service``, ``robot_sim``,
``monitor``) and not the application (``sas_stack``); the import-linter contracts in
``pyproject.toml`` enforce it.
"""
