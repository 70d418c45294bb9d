import numpy as np

from sepsis_rl.features.sofa import sofa_components, sofa_score

HEALTHY = {
    "PaO2_FiO2": 450.0,
    "mechvent": 0.0,
    "Platelets_count": 250.0,
    "Total_bili": 0.8,
    "MeanBP": 85.0,
    "vaso_dose": 0.0,
    "GCS": 15.0,
    "Creatinine": 1.0,
    "urine_output": 400.0,
}


def organ(name, **values):
    columns = {
        key: np.atleast_1d(np.asarray(value, dtype=float)) for key, value in {**HEALTHY, **values}.items()
    }
    size = max(len(value) for value in columns.values())
    return sofa_components({key: np.broadcast_to(value, size) for key, value in columns.items()})[
        name
    ].tolist()


def test_organ_thresholds_of_vincent_1996():
    assert organ("coagulation", Platelets_count=[150, 149, 99, 49, 19]) == [0, 1, 2, 3, 4]
    assert organ("liver", Total_bili=[1.1, 1.2, 2.0, 6.0, 12.0]) == [0, 1, 2, 3, 4]
    assert organ("nervous", GCS=[15, 14, 12, 9, 5]) == [0, 1, 2, 3, 4]
    assert organ("renal", Creatinine=[1.1, 1.2, 2.0, 3.5, 5.0]) == [0, 1, 2, 3, 4]


def test_respiration_above_two_needs_ventilation():
    assert organ("respiration", PaO2_FiO2=[400, 399, 299, 199, 99]) == [0, 1, 2, 2, 2]
    assert organ("respiration", PaO2_FiO2=[400, 399, 299, 199, 99], mechvent=1) == [0, 1, 2, 3, 4]


def test_cardiovascular_from_map_and_norepinephrine_equivalent_dose():
    assert organ("cardiovascular", MeanBP=[70, 69, 69, 90], vaso_dose=[0, 0, 0.1, 0.11]) == [0, 1, 3, 4]


def test_renal_takes_the_worse_of_creatinine_and_urine_per_day():
    # 4-hour urine x 6 = per day: 80 mL -> 480 (< 500: 3), 30 mL -> 180 (< 200: 4), unknown -> creatinine
    assert organ("renal", urine_output=[84, 80, 30, np.nan], Creatinine=[1.0, 1.0, 1.0, 2.5]) == [0, 3, 4, 2]


def test_total_is_the_sum_of_the_six():
    values = {**HEALTHY, "Platelets_count": 90.0, "GCS": 9.0, "vaso_dose": 0.05}
    assert sofa_score({key: np.array([value]) for key, value in values.items()}).tolist() == [2 + 3 + 3]
