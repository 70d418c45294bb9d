"""The synthetic cohort (simulator, physician, physiology), the input readers and their schema.

With gymnasium installed, importing this package registers the environments `SepsisRL/Sepsis-v0`
(`sepsis_rl.cohort.gym`, the simulator) and `SepsisRL/ICU-Sepsis-v0` (`sepsis_rl.cohort.icu_sepsis_gym`,
the icu-sepsis package's environment as our policies observe it), each loaded only when
`gymnasium.make` builds it, as gymnasium documents for third-party environments.
"""

import importlib.util

GYM_ENV_ID = "SepsisRL/Sepsis-v0"
ICU_SEPSIS_ENV_ID = "SepsisRL/ICU-Sepsis-v0"

if importlib.util.find_spec("gymnasium") is not None:
    import gymnasium

    gymnasium.register(
        id=GYM_ENV_ID,
        entry_point="sepsis_rl.cohort.gym:SepsisEnv",
        vector_entry_point="sepsis_rl.cohort.gym:SepsisVectorEnv",
    )
    gymnasium.register(
        id=ICU_SEPSIS_ENV_ID, entry_point="sepsis_rl.cohort.icu_sepsis_gym:ObservedIcuSepsisEnv"
    )
