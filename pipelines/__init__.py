"""Stage functions the CLI calls: they own paths, file formats, manifests and progress bars."""
