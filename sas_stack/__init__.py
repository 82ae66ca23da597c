"""The application: the ``sas-stack`` commands on top of the four nodes and the base.

- ``cli``: ``sas-stack run|simulate|check|scan|bench|replay|plot``;
- ``launcher``: ``run``, the whole stack as separate processes over Zenoh;
- ``simulate``: the in-process lockstep runner and the run recorder (verdict, trace,
  summary) that ``run`` shares;
- ``preflight``: the path checked on its IK branch before any motion;
- ``config``: a whole scenario, composed from the sections each package validates;
- ``bench``, ``bench_stack``, ``scan``: benchmarks and families of runs.

Layer: application. It may import everything (the nodes and the base); nothing imports it.
"""
