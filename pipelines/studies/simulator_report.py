"""Regenerate reports/simulator.md and reports/figures/simulator_*.png: the simulator's calibration.

    sepsis-rl study simulator [--patients 17898] [--rollout-patients 5000] [--seed 0] [--out reports]

Every number in the report comes from this run: the cohort's marginals against the paper's Table 3,
missingness per feature, the physician's action mix (histogram and 5 x 5 heatmap, bins fitted on
the cohort as preprocess does), the true mortality of each reference policy, the correlation of
the eq. 15 hand reward with the outcome, and how early hypotension surfaces in the labs later.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipelines.run.artifacts import save_figure, write_text
from pipelines.studies.config import SimulatorReportConfig
from sepsis_rl.actions import N_BINS
from sepsis_rl.cohort.simulator import REFERENCE_POLICIES, generate_cohort, rollout
from sepsis_rl.data.schema import FEATURE_COLUMNS, HOURS_PER_STEP, STAY_COLUMN
from sepsis_rl.features.aggregation import aggregate_to_steps
from sepsis_rl.features.transform import LOG_OFFSET, CohortTransform, TransformConfig
from sepsis_rl.markdown import markdown_table, percent
from sepsis_rl.policy.reference import ObservationRule

# The paper's Table 3 (appendix D.1): survivors / non-survivors of the 17,898 MIMIC-III stays.
PAPER_TABLE_3 = {
    "survivors": {"% female": 43.6, "mean age": 63.2, "hours in ICU": 57.6, "population": 15583},
    "non-survivors": {"% female": 47.0, "mean age": 69.9, "hours in ICU": 58.8, "population": 2315},
}
EARLY_HOURS = 12  # "early": the first 12 hours of the stay


def interval_comparison(interval: tuple[float, float], other: tuple[float, float]) -> str:
    """`below` or `above` where one 95% interval lies wholly on that side of the other, else
    `inconclusive`: overlapping intervals do not say which value is the larger."""
    if interval[1] < other[0]:
        return "below"
    if interval[0] > other[1]:
        return "above"
    return "inconclusive"


def policy_findings(results: dict, observed: float) -> str:
    """What the reference policies' mortality intervals say: the cohort against the physician's
    closed loop, the observation rule against the physician, the oracle against the observation rule
    (each where both are in `results`)."""
    physician = results["physician"].mortality_ci
    inside = physician[0] <= observed <= physician[1]
    sentences = [
        "The cohort's observed mortality is "
        + (
            "inside the physician's 95% interval: the cohort is that same loop, so the gap is sampling."
            if inside
            else "outside the physician's 95% interval: more than the sampling of new patients."
        )
    ]
    rule, oracle = results.get("observation rule"), results.get("oracle")
    if rule is not None:
        sentences.append(
            {
                "below": "The observation rule's mortality is below the physician's (95% intervals apart): "
                "the physician is beatable from what is observed.",
                "above": "The observation rule's mortality is above the physician's (95% intervals apart).",
                "inconclusive": "The observation rule against the physician is inconclusive (their 95% "
                "intervals overlap).",
            }[interval_comparison(rule.mortality_ci, physician)]
        )
    if rule is not None and oracle is not None:
        sentences.append(
            {
                "below": "The oracle's is below the observation rule's: what the hidden state is worth beyond "
                "the observed one.",
                "above": "The oracle's is above the observation rule's: the hidden state did not help it.",
                "inconclusive": "The oracle against the observation rule is inconclusive (their 95% intervals "
                "overlap).",
            }[interval_comparison(oracle.mortality_ci, rule.mortality_ci)]
        )
    return " ".join(sentences)


def correlation_findings(shaping: float, final_sofa: float) -> str:
    """What the two correlations with survival say: the shaping's sign, and which is the closer."""
    sign = "rises" if shaping > 0 else "falls" if shaping < 0 else "does not move"
    closer = "less" if abs(shaping) < abs(final_sofa) else "more" if abs(shaping) > abs(final_sofa) else "as"
    return (
        f"The summed shaping {sign} with survival, {closer} closely than the final SOFA alone"
        + (" does" if closer == "as" else "")
        + "; the outcome also depends on hidden damage, frailty and chance that neither observes."
    )


def delayed_credit_findings(shock: dict[str, float], rest: dict[str, float]) -> str:
    """What the early-shock group's hourly means (`map_0`, `map_20`, `creatinine_0`, `creatinine_20`,
    `creatinine_44`, `mortality`) say against the rest's: whether its pressure gap narrows by hour 20,
    whether its creatinine keeps rising to hour 44, whether it dies more often."""
    gap_0, gap_20 = rest["map_0"] - shock["map_0"], rest["map_20"] - shock["map_20"]
    pressure = (
        f"The early-shock group's MAP gap to the rest narrows from {gap_0:.1f} to {gap_20:.1f} mmHg by hour 20"
        if abs(gap_20) < abs(gap_0)
        else f"The early-shock group's MAP gap to the rest does not narrow by hour 20 ({gap_0:.1f}, then {gap_20:.1f} mmHg)"
    )
    rising = shock["creatinine_0"] < shock["creatinine_20"] < shock["creatinine_44"]
    creatinine = (
        "its creatinine keeps rising to hours 44-47"
        if rising
        else "its creatinine does not keep rising to hours 44-47"
    )
    deaths = "more" if shock["mortality"] > rest["mortality"] else "no more"
    return f"{pressure}; {creatinine}; and it dies {deaths} often than the rest."


def withheld_start_findings(
    map_gap: tuple[float, float], withheld: tuple[float, float], treated: tuple[float, float]
) -> str:
    """What withholding said: the MAP gap (treated - withheld) at hours 8 and 24, and the two
    mortality intervals."""
    pressure = (
        f"The MAP gap narrows from {map_gap[0]:.1f} mmHg at hour 8 to {map_gap[1]:.1f} at hour 24"
        if abs(map_gap[1]) < abs(map_gap[0])
        else f"The MAP gap does not narrow from hour 8 ({map_gap[0]:.1f} mmHg) to hour 24 ({map_gap[1]:.1f})"
    )
    outcome = {
        "above": "mortality withheld is above mortality treated (95% intervals apart): the damage of those 8 "
        "hours stays in the outcome, and credit for it belongs to the first two steps",
        "below": "mortality withheld is below mortality treated (95% intervals apart)",
        "inconclusive": "whether withholding changed mortality is inconclusive here (the 95% intervals "
        "overlap; the patients are the same, so a paired comparison would say more)",
    }[interval_comparison(withheld, treated)]
    return f"{pressure}; {outcome}."


def write_report(config: SimulatorReportConfig, out: Path) -> Path:
    """out/simulator.md and its figures in out/figures/."""
    return write_text(out / "simulator.md", build_report(config, out))


def build_report(config: SimulatorReportConfig, out: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    patients, rollout_patients, seed = config.patients, config.rollout_patients, config.seed
    figures = out / "figures"
    hourly = generate_cohort(patients, seed)
    steps = aggregate_to_steps(hourly)
    transform = CohortTransform.fit(steps, steps[STAY_COLUMN].unique(), TransformConfig())
    table = transform.transform(steps)
    stays = stay_summary(hourly)
    results = {name: rollout(name, rollout_patients, seed + 1) for name in REFERENCE_POLICIES}
    results["observation rule"] = rollout(ObservationRule(transform), rollout_patients, seed + 1, transform)

    sections = [
        "# The synthetic cohort and its ground-truth simulator: calibration\n",
        f"Regenerate: `sepsis-rl study simulator --patients {patients} "
        f"--rollout-patients {rollout_patients} --seed {seed}`. Cohort: {patients:,} stays, seed {seed}, "
        "treated by the simulated physician (timings: benchmarks/simulator.py). "
        f"Policies: {rollout_patients:,} new patients, seed {seed + 1}, the same patients for "
        "every policy. The model and its equations: `sepsis_rl/cohort/physiology.py` (P1-P16).\n",
        _table_3_section(stays),
        _policy_section(results, stays, figures),
        _action_section(table, transform, figures),
        _hand_reward_section(table),
        _delayed_credit_section(hourly, stays, figures),
        _withheld_start_section(transform, rollout_patients, seed + 1),
        _missingness_section(hourly),
    ]
    return "\n".join(sections)


class WithheldStart(ObservationRule):
    """The observation rule, but no drug in the first `withheld` windows; keeps the raw MeanBP and
    creatinine of the states it is shown (one array per window) to compare what the vitals show."""

    def __init__(self, transform: CohortTransform, withheld: int) -> None:
        super().__init__(transform)
        self.withheld, self.seen = withheld, []
        self.decode = {
            f: (transform.features.index(f), transform.kinds[transform.features.index(f)], transform)
            for f in ("MeanBP", "Creatinine")
        }

    def raw(self, states: np.ndarray, feature: str) -> np.ndarray:
        index, kind, transform = self.decode[feature]
        encoded = states[:, index] * transform.stds[index] + transform.means[index]
        return np.exp(encoded) - LOG_OFFSET if kind == "log" else encoded

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        self.seen.append({f: self.raw(states, f).mean() for f in self.decode})
        if len(self.seen) <= self.withheld:
            return np.zeros(len(states), dtype=np.int64)
        return super().greedy_action(states)


def stay_summary(hourly: pd.DataFrame) -> pd.DataFrame:
    """One row per stay of an hourly cohort: outcomes, length, demographics, ventilation."""
    return hourly.groupby(STAY_COLUMN, sort=True).agg(
        died=("died_in_hosp", "first"),
        died_90d=("mortality_90d", "first"),
        hours=("charttime", "size"),
        age=("age", "first"),
        female=("gender", "first"),
        weight=("Weight_kg", "first"),
        readmission=("re_admission", "first"),
        elixhauser=("elixhauser", "first"),
        mechvent=("mechvent", "max"),
    )


def _table_3_section(stays: pd.DataFrame) -> str:
    lines = [
        "## Patients against the paper's Table 3\n",
    ]
    rows = []
    for group, died in (("survivors", 0), ("non-survivors", 1)):
        paper = PAPER_TABLE_3[group]
        ours = stays[stays["died"] == died]
        rows.append(
            [
                group,
                "paper",
                paper["% female"],
                paper["mean age"],
                paper["hours in ICU"],
                f"{paper['population']:,}",
            ]
        )
        rows.append(
            [group, "simulated", f"{100 * ours['female'].mean():.1f}", f"{ours['age'].mean():.1f}"]
            + [f"{ours['hours'].mean():.1f}", f"{len(ours):,}"]
        )
    header = ["group", "source", "% female", "mean age", "hours in ICU", "population"]
    lines.append(markdown_table(header, rows))
    paper_mortality = 100 * 2315 / (2315 + 15583)
    steps = (stays["hours"] + HOURS_PER_STEP - 1) // HOURS_PER_STEP
    lines += [
        "",
        f"In-hospital mortality: simulated {100 * stays['died'].mean():.2f}% (paper {paper_mortality:.2f}%); "
        f"90-day {100 * stays['died_90d'].mean():.2f}%. Weight {stays['weight'].mean():.1f} kg, readmission "
        f"{100 * stays['readmission'].mean():.1f}%, Elixhauser {stays['elixhauser'].mean():.2f}, ventilated at "
        f"some point {100 * stays['mechvent'].mean():.1f}%. Stay length: {steps.min()}-{steps.max()} steps "
        f"(mean {steps.mean():.2f}); {100 * (steps < 18).mean():.1f}% end before 72 h by death or discharge.\n",
    ]
    return "\n".join(lines)


def _policy_section(results: dict, stays: pd.DataFrame, figures: Path) -> str:
    import matplotlib.pyplot as plt

    observed = stays["died"].mean()
    lines = [
        "## True mortality of the reference policies\n",
    ]
    physician = results["physician"].mortality
    rows = []
    for name, result in results.items():
        low, high = result.mortality_ci
        rows.append(
            [name, f"{100 * result.mortality:.2f}%", f"{100 * low:.2f}-{100 * high:.2f}%"]
            + [f"{100 * result.mortality_90d:.2f}%", f"{result.mean_return:.2f}"]
            + [f"{100 * (result.mortality - physician):+.2f} points"]
        )
    header = ["policy", "mortality", "95% interval", "90-day", "mean return (gamma 0.99)"]
    lines.append(markdown_table([*header, "difference to physician"], rows))
    lines += [
        "",
        f"Observed mortality of the cohort: {100 * observed:.2f}%; the physician in closed loop on new "
        f"patients: {100 * physician:.2f}% ({100 * (physician - observed):+.2f} points). {policy_findings(results, observed)} "
        "Random and oracle give the bins' median doses "
        "(DEFAULT_IV_BIN_MEDIAN / DEFAULT_VASO_BIN_MEDIAN in `sepsis_rl/cohort/physician.py`). "
        "The observation rule (`ObservationRule` in `sepsis_rl/policy/reference.py`) is a three-line Policy on the "
        "normalised observed state, run through the same closed loop as a trained policy "
        "(aggregate_to_steps + the cohort's fitted transform, bins at the transform's medians).\n",
        "![mortality](figures/simulator_policies.png)\n",
    ]
    figure, axis = plt.subplots(figsize=(6, 3.2))
    names = list(results)
    values = [100 * results[name].mortality for name in names]
    errors = np.array(
        [
            [
                100 * (results[n].mortality - results[n].mortality_ci[0]),
                100 * (results[n].mortality_ci[1] - results[n].mortality),
            ]
            for n in names
        ]
    ).T
    axis.bar(
        names,
        values,
        yerr=errors,
        color=["tab:blue", "tab:gray", "tab:orange", "tab:green", "tab:purple"],
        capsize=4,
    )
    axis.tick_params(axis="x", labelrotation=20)
    axis.axhline(100 * observed, color="black", linestyle="--", linewidth=1, label="cohort (observed)")
    axis.set_ylabel("in-hospital mortality (%)")
    axis.legend()
    save_figure(figures / "simulator_policies.png", figure)
    return "\n".join(lines)


def _action_section(table: pd.DataFrame, transform: CohortTransform, figures: Path) -> str:
    import matplotlib.pyplot as plt

    counts = np.bincount(table["action"], minlength=N_BINS * N_BINS)
    share = counts / counts.sum()
    fluid, vaso = table["iv_bin"].to_numpy() > 0, table["vaso_bin"].to_numpy() > 0
    figure, (bars, heat) = plt.subplots(1, 2, figsize=(11, 3.6), gridspec_kw={"width_ratios": [2, 1]})
    bars.bar(np.arange(N_BINS * N_BINS), counts, color="tab:blue")
    bars.set_xlabel("action = 5 * iv_bin + vaso_bin")
    bars.set_ylabel("4-hour steps")
    bars.set_title("physician (simulated cohort)")
    image = heat.imshow(counts.reshape(N_BINS, N_BINS), origin="lower", cmap="Blues")
    heat.set_xlabel("vasopressor bin")
    heat.set_ylabel("IV fluid bin")
    figure.colorbar(image, ax=heat)
    save_figure(figures / "simulator_actions.png", figure)
    return "\n".join(
        [
            "## The physician's actions (compare the paper's Figure 4)\n",
            "Bins fitted on the cohort as `preprocess` does: IV fluid medians "
            f"{np.round(transform.iv_bin_median, 1).tolist()} "
            f"mL/4 h, vasopressor medians {np.round(transform.vaso_bin_median, 3).tolist()} mcg/kg/min. "
            f"Of {len(table):,} steps: no drug {100 * share[0]:.1f}%, fluid only {100 * (fluid & ~vaso).mean():.1f}%, "
            f"vasopressor only {100 * (~fluid & vaso).mean():.1f}%, both {100 * (fluid & vaso).mean():.1f}%. "
            f"Actions seen: {int((counts > 0).sum())} of 25 (rarest: {int(counts.min()):,} steps).\n",
            "![actions](figures/simulator_actions.png)\n",
        ]
    )


def _hand_reward_section(table: pd.DataFrame) -> str:
    shaping = (table["reward_hand"] - table["reward_terminal"]).groupby(table[STAY_COLUMN]).sum()
    survived = 1 - table.groupby(STAY_COLUMN)["died"].first()
    final_sofa = table.groupby(STAY_COLUMN)["sofa"].last()
    correlation = np.corrcoef(shaping, survived)[0, 1]
    sofa_correlation = np.corrcoef(final_sofa, survived)[0, 1]
    return "\n".join(
        [
            "## The hand-designed reward of eq. 15 against the outcome\n",
            "SOFA and lactate as preprocess computes them (`sepsis_rl/features/sofa.py`, `rewards.py`, "
            "C0 = -0.025, C1 = -0.125, C2 = -2).",
            f"Pearson correlation between a stay's summed eq. 15 shaping and survival: **{correlation:.3f}** "
            f"(final-step SOFA against survival: {sofa_correlation:.3f}). "
            f"{correlation_findings(correlation, sofa_correlation)}\n",
        ]
    )


def _delayed_credit_section(hourly: pd.DataFrame, stays: pd.DataFrame, figures: Path) -> str:
    import matplotlib.pyplot as plt

    hour = hourly.groupby(STAY_COLUMN).cumcount().to_numpy()
    early = hourly[hour < EARLY_HOURS]
    hypotensive_hours = (early["MeanBP"] < 65).groupby(early[STAY_COLUMN]).sum()
    shocked = hypotensive_hours.reindex(stays.index).fillna(0).to_numpy() >= EARLY_HOURS / 2
    groups = pd.Series(np.where(shocked, "early shock", "no early shock"), index=stays.index)
    hourly_group = groups.reindex(hourly[STAY_COLUMN]).to_numpy()
    figure, (creatinine, bp) = plt.subplots(1, 2, figsize=(10, 3.4))
    lines = [
        "## Delayed credit: early shock surfaces hours later\n",
        f"Stays with at least {EARLY_HOURS // 2} hypotensive hours (MAP < 65) in their first {EARLY_HOURS} h "
        "against the rest: mean MAP and creatinine (renal damage, P13) by hour of stay.\n",
    ]
    table = []
    means = {}
    for name in ("early shock", "no early shock"):
        rows = hourly[hourly_group == name]
        row_hour = hour[hourly_group == name]
        by_hour_creatinine = rows["Creatinine"].groupby(row_hour).mean()
        by_hour_bp = rows["MeanBP"].groupby(row_hour).mean()
        window = lambda series, start: series.loc[start : start + 3].mean()
        mortality = 100 * stays.loc[groups == name, "died"].mean()
        means[name] = {
            "map_0": window(by_hour_bp, 0),
            "map_20": window(by_hour_bp, 20),
            **{f"creatinine_{start}": window(by_hour_creatinine, start) for start in (0, 20, 44)},
            "mortality": mortality,
        }
        table.append(
            [name, f"{int((groups == name).sum()):,}", f"{mortality:.1f}%"]
            + [f"{window(by_hour_bp, start):.1f}" for start in (0, 20)]
            + [f"{window(by_hour_creatinine, start):.2f}" for start in (0, 20, 44)]
        )
        creatinine.plot(by_hour_creatinine.rolling(6, min_periods=1).mean(), label=name)
        bp.plot(by_hour_bp.rolling(3, min_periods=1).mean(), label=name)
    creatinine.set_xlabel("hour of stay")
    creatinine.set_ylabel("creatinine (mg/dL), 6 h mean")
    bp.set_xlabel("hour of stay")
    bp.set_ylabel("MAP (mmHg), 3 h mean")
    bp.legend()
    save_figure(figures / "simulator_delayed_credit.png", figure)
    header = ["group", "stays", "mortality", "MAP h0-3", "MAP h20-23", "creatinine h0-3", "creatinine h20-23"]
    lines += [markdown_table([*header, "creatinine h44-47"], table)]
    lines += ["", delayed_credit_findings(means["early shock"], means["no early shock"]) + "\n"]
    lines += ["![delayed credit](figures/simulator_delayed_credit.png)\n"]
    return "\n".join(lines)


def _withheld_start_section(transform: CohortTransform, rollout_patients: int, seed: int) -> str:
    """An intervention on the same patients: withhold all drugs for the first 8 h, then treat."""
    treated, withheld = WithheldStart(transform, withheld=0), WithheldStart(transform, withheld=2)
    results = {policy: rollout(policy, rollout_patients, seed, transform) for policy in (treated, withheld)}
    lines = [
        "## Delayed credit, by intervention: withholding treatment for the first 8 hours\n",
        "The observation rule against the same rule with no drug in windows 0-1, on the same "
        f"{rollout_patients:,} patients (one seed). Means of what the policy is shown at each decision "
        "(the state of the "
        "last completed window, raw units):\n",
        markdown_table(
            ["decision at hour", "MAP, treated from h0", "MAP, withheld 8 h", "creatinine, treated"]
            + ["creatinine, withheld"],
            (
                [
                    4 * window,
                    f"{treated.seen[window]['MeanBP']:.1f}",
                    f"{withheld.seen[window]['MeanBP']:.1f}",
                ]
                + [f"{treated.seen[window]['Creatinine']:.2f}", f"{withheld.seen[window]['Creatinine']:.2f}"]
                for window in (2, 3, 6, 12, 17)
            ),
        ),
    ]
    difference = results[withheld].mortality - results[treated].mortality
    lines += [
        "",
        f"Mortality: {100 * results[treated].mortality:.2f}% treated from the start, "
        f"{100 * results[withheld].mortality:.2f}% withheld ({100 * difference:+.2f} points). "
        + withheld_start_findings(
            tuple(treated.seen[window]["MeanBP"] - withheld.seen[window]["MeanBP"] for window in (2, 6)),
            results[withheld].mortality_ci,
            results[treated].mortality_ci,
        )
        + "\n",
    ]
    return "\n".join(lines)


def _missingness_section(hourly: pd.DataFrame) -> str:
    missing = hourly[list(FEATURE_COLUMNS)].isna().mean()
    lines = [
        "## Missingness per feature (share of hourly rows without a value)\n",
    ]
    cells = [value for feature, share in missing.items() for value in (feature, percent(share))]
    cells += [""] * (-len(cells) % 6)  # three (feature, missing) pairs a row, the last filled with blanks
    lines.append(
        markdown_table(
            ["feature", "missing"] * 3, [cells[start : start + 6] for start in range(0, len(cells), 6)]
        )
    )
    lines.append(
        "\nVitals are charted hourly (3% gaps), temperature and GCS every 2-6 h, FiO2 hourly on the "
        "ventilator, blood gases every 4-12 h, the other labs every 4-24 h.\n"
    )
    return "\n".join(lines)
