"""Singularity Avoidance System (SAS): the pure core and, later, its Zenoh node.

The modules follow the blocks of Fig. 1 of "Smart changes of the end-effector orientation
for the automatic handling of singular configurations" (Ghilardelli, Guarino Lo Bianco,
Locatelli):

- ``kinematics``: robot model on pinocchio (FK, Jacobian, J̇q̇) and the closed-form IK;
- ``detector``: Singularity Detector (SD), eq. (5);
- ``modifier``: Orientation Modifier (OM), eqs. (6)-(10);
- ``bounds``: Equivalent Bounds Evaluator (EBE), eqs. (15)-(22) and the LP (28)-(32);
- ``lp``: the warm-started simplex on the dual that solves that LP;
- ``filters``: Nonlinear Filtering System (NFS);
- ``synthesizer``: Orientation Synthesizer (OS), eqs. (11)-(14);
- ``sas``: one 2 ms cycle of the whole chain.
"""
