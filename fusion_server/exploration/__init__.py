"""Team exploration: frontier targets on the fused map, claims per scout, coverage (docs/design.md "Team
exploration"). Pure planning in ``field``, ``grid``, ``travel``, ``planner`` and ``coverage``; ``overrides``
is the tiny store protocol; ``service`` reads the registry. Nothing here knows Zenoh or HTTP."""
