"""The typer app: thin commands that parse options, build a config, call one pipeline function."""
