"""sepsis-rl: trajectory-preference credit assignment for offline clinical RL.

Rooms (imports point down only): cohort -> features -> reward -> policy -> evaluation, and maze
on top of reward. See docs/architecture.md for the data contract between stages.
"""

__version__ = "0.1.0"
