"""Launchers for the parts a deployment runs beside ScoutMap's own programs: a throwaway PostgreSQL
cluster and real ``zenohd`` routers. Used by ``make cluster`` and by the integration tests; never
imported by ``agent``, ``fusion_server`` or ``schemas``."""
