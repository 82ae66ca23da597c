"""Singularity Avoidance System (SAS): the pure core and its Zenoh node.

The modules follow the blocks of Fig. 1 of "Smart changes of the end-effector orientation
for the automatic handling of singular configurations" (Ghilardelli, Guarino Lo Bianco,
Locatelli):

- ``detector``: Singularity Detector (SD), eq. (5);
- ``modifier``: Orientation Modifier (OM), eqs. (6)-(10);
- ``bounds``: Equivalent Bounds Evaluator (EBE), eqs. (15)-(22) and the LP (28)-(32);
- ``lp``: the warm-started simplex on the dual that solves that LP;
- ``filters``: Nonlinear Filtering System (NFS);
- ``synthesizer``: Orientation Synthesizer (OS), eqs. (11)-(14);
- ``sas``: one 2 ms cycle of the whole chain;
- ``config``: validation of the SAS parameters (``config/sas.toml``, a scenario's ``[sas]``);
- ``telemetry``: a cycle's output as the wire contract's TELEMETRY;
- ``highs_reference``: HiGHS on the same LPs, for tests and benchmarks;
- ``node``: the Zenoh shell, ``sas-service``.

The robot model (FK, Jacobian, J̇q̇, the closed-form IK) is the base's (``sas_base.kinematics``).

Layer: node. It imports the base (``sas_base``) only: never another node package
(``planner``, ``robot_sim``, ``monitor``) nor the application (``sas_stack``). The core
modules import no Zenoh, PyBullet or Rerun: only ``node`` talks to the network.
"""
