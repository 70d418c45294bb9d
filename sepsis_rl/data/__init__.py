"""The trajectory table: its schema (`schema`), the one reader and validator (`table`) and the views
every stage reads it through (`views`: transitions, logged steps, the trajectory batch, returns).

Below `cohort` and `features`, which both name its columns: the package imports no core package
above it, only `actions`, `errors` and the reward core (which imports none of them).
"""
