"""The application: the ``sas-stack`` commands on top of the four nodes and the base.

- ``cli/``: the command line, one module per command group;
- ``run/``: the stack runner: the launcher, processes and router, access and keys, link
  watching, records, the verdict and summary, the in-process run and the pre-flight;
- ``lab/``: the paper lab: Table I and the figures, scans, baselines, benchmarks;
- ``tools/``: the tools around a run: the bus, export, check-planner, the config reference;
- ``config``: a whole scenario, composed from the sections each package validates.

Layer: application. It may import everything (the nodes and the base); nothing imports it.
Inside it: ``cli`` > ``lab`` | ``tools`` > ``run`` > ``config`` (import-linter).
"""
