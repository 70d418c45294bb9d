"""What chains stages and writes reports: the experiment grid and its executors, the paper report,
the OPE study, policy quality, the simulator report and the demo."""
