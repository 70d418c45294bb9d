"""The stages: one module per command. Each imports the core and `pipelines.run`, never another stage."""
