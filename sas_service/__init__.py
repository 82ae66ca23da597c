"""Singularity Avoidance System (SAS): the pure core and its Zenoh node.

The core follows the blocks of Fig. 1 of "Smart changes of the end-effector orientation for
the automatic handling of singular configurations" (Ghilardelli, Guarino Lo Bianco,
Locatelli):

- ``core/``: the pure SAS, for embedding (``docs/api.md``): ``detector`` (SD, eq. 5),
  ``modifier`` (OM, eqs. 6-10) and the look-ahead (``look_ahead``, its Python reference
  ``look_ahead_reference``), ``bounds`` and ``lp`` (EBE, eqs. 15-22, the LP 28-32),
  ``filters`` (NFS), ``synthesizer`` (OS, eqs. 11-14), ``cycle`` (one 2 ms cycle, the
  pipeline in that order), ``state`` and ``stops`` (its types, faults and controlled stop),
  ``hybrid`` and ``time_scaling`` (the SAS with time scaling), ``config`` and ``modes``;
- ``shell/``: the Zenoh node around it: the compute loop, the lead and sync links, the
  reference window and intake, telemetry, rejoin, queryables;
- ``node``: ``sas-service``'s ``main()``.

The robot model (FK, Jacobian, J̇q̇, the closed-form IK) is the base's (``sas_base.kinematics``).

Layer: node. It imports the base (``sas_base``) only: never another node package
(``planner``, ``robot_sim``, ``monitor``) nor the application (``sas_stack``). The core imports
no Zenoh, PyBullet or Rerun, nor its shell (import-linter contracts in ``pyproject.toml``).
"""
