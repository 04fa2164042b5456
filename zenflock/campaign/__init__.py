"""`zenflock campaign`: seeded encounter campaigns flown in the harness (issue 13).

Modules: `generate` (encounters from a seed), `feasibility` (avoidable or not, before
flight), `fly` (one encounter with and without avoidance, measured), `executor` (local
processes or a Dask cluster; resume), `report` (tables and plots), `cli`.
"""
