"""PyBullet emulation of the Smart SiX and its controller (the link's clock master).

Not built yet: the distributed stack (its own issue) puts the emulator here, on the URDF of
``config/`` and the bound checks of :mod:`sas_stack.simulate`.
"""
