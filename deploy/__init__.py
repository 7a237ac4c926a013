"""Running ScoutMap past one machine: the topology described once (``topology``), ``make cluster``
(``cluster``), and launchers for the parts a deployment runs beside ScoutMap's own programs: real
``zenohd`` routers (``zenohd``), a throwaway PostgreSQL cluster (``postgres``) and child processes
(``process``). Used by ``make cluster`` and the integration tests; never imported by ``agent``,
``fusion_server``, ``schemas`` or ``sim_fleet``, and not installed with them (it runs from the clone)."""
