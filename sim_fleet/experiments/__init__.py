"""The paper's experiments, reproducible: ``sim-fleet experiment NAME`` (docs/design.md "Experiments").

One module per experiment (``ramps``, ``slopes``, ``lunar_routes``, ``drift``, ``transfer``), the runs
and their resume in ``runs``, statistics in ``stats``, the results files and report in ``output``, the
cell selections shared by the analyses in ``cells``, the table of experiments in ``registry``.
"""
