"""The run folder: paths, atomic writes, manifests, locks, caches, progress."""
