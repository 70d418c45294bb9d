"""The pipelines: `stages/` (one module per command), `studies/` (what chains stages and writes
reports) and `run/` (the run folder: artifacts, caches, progress)."""
