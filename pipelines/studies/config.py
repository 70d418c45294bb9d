"""The settings of the studies that the CLI turns into flags, apart from the studies themselves so
that `sepsis-rl study --help` imports none of their code (the policy-quality and OPE studies read
their whole settings from a TOML file, so their config models stay beside them)."""

from __future__ import annotations

import pydantic

from sepsis_rl.config import StrictConfig


class SimulatorReportConfig(StrictConfig):
    """reports/simulator.md: the synthetic cohort's calibration and the reference policies' truth."""

    patients: int = pydantic.Field(17_898, gt=0, description="cohort stays (the paper's 17,898)")
    rollout_patients: int = pydantic.Field(5000, gt=0, description="new patients per reference policy")
    seed: int = pydantic.Field(0, ge=0, description="the cohort's seed; the new patients are seed + 1")
