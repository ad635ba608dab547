"""Result tables in the layout of the paper's Table 2, as Markdown, CSV and LaTeX.

Robertshaw et al. 2025, Table 2: one row per task and a "Mean" row over all episodes; for each
agent the success rate (%), the procedure time of successful episodes (s) and the path ratio (%),
each as mean +/- standard deviation over episodes. Here each agent also gets the safety columns,
the mean and peak guidewire-tip contact force (N), and the compared pair of agents gets the p-value
of a two-tailed paired t-test per column (`algos.study.stats`). The same layout with one row per
patient is the per-patient breakdown. The CSV holds the unrounded numbers.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from dataclasses import dataclass, field

from algos.evaluation import group_records, summarise
from algos.study.stats import SIGNIFICANCE
from envs.outcomes import OUTCOMES

MEAN_ROW = "Mean"

#: Displayed columns per agent: (heading, summary key, scale, decimals).
AGENT_COLUMNS = (
    ("SR (%)", "success_rate", 100.0, 0),
    ("PT (s)", "procedure_time_s", 1.0, 1),
    ("PR (%)", "path_ratio", 100.0, 0),
    ("Mean force (N)", "mean_tip_force_n", 1.0, 3),
    ("Peak force (N)", "peak_tip_force_n_mean", 1.0, 3),
)
#: Tested metric of each displayed column (same order as AGENT_COLUMNS).
TESTED = ("success_rate", "procedure_time_s", "path_ratio", "mean_tip_force_n", "peak_tip_force_n")

#: Numeric CSV columns: (name, summary key, scale).
CSV_COLUMNS = (
    ("episodes", "episodes", 1.0),
    ("successful_episodes", "successful_episodes", 1.0),
    ("success_rate_pct", "success_rate", 100.0),
    ("success_rate_pct_sd", "success_rate_sd", 100.0),
    ("procedure_time_s", "procedure_time_s", 1.0),
    ("procedure_time_s_sd", "procedure_time_s_sd", 1.0),
    ("path_ratio_pct", "path_ratio", 100.0),
    ("path_ratio_pct_sd", "path_ratio_sd", 100.0),
    ("mean_tip_force_n", "mean_tip_force_n", 1.0),
    ("mean_tip_force_n_sd", "mean_tip_force_n_sd", 1.0),
    ("peak_tip_force_n_mean", "peak_tip_force_n_mean", 1.0),
    ("peak_tip_force_n_sd", "peak_tip_force_n_mean_sd", 1.0),
    ("peak_tip_force_n_max", "peak_tip_force_n", 1.0),
)
P_VALUE_FIELDS = (
    *("grouping", "group", "agent_a", "agent_b", "metric"),
    *("pairs", "mean_difference", "t_statistic", "p_value"),
)


@dataclass
class Table:
    """A rendered table: a first header column, column groups (one per agent, and the p-values)."""

    title: str
    row_heading: str
    groups: list[tuple[str, list[str]]]
    #: Cells: (mean, sd, decimals) for a statistic, ("p", value) for a p-value.
    rows: list[tuple[str, list[tuple]]]
    notes: list[str] = field(default_factory=list)

    def to_markdown(self) -> str:
        header = [self.row_heading] + [f"{group}: {name}" for group, names in self.groups for name in names]
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for label, cells in self.rows:
            lines.append("| " + " | ".join([label, *(_cell(c, latex=False) for c in cells)]) + " |")
        return "\n".join([f"### {self.title}", "", *(f"- {note}" for note in self.notes), "", *lines]) + "\n"

    def to_latex(self) -> str:
        spec = "c|" + "|".join("c" * len(names) for _, names in self.groups)
        top = " & ".join(
            [f"\\multirow{{2}}{{*}}{{\\textbf{{{_tex(self.row_heading)}}}}}"]
            + [f"\\multicolumn{{{len(names)}}}{{c}}{{\\textbf{{{_tex(group)}}}}}" for group, names in self.groups]
        )
        second = " & ".join(["", *(f"\\textbf{{{_tex(name)}}}" for _, names in self.groups for name in names)])
        lines = ["\\begin{tabular}{" + spec + "}", top + " \\\\", second + " \\\\ \\hline"]
        for index, (label, cells) in enumerate(self.rows):
            line = " & ".join([_tex(label), *(_cell(c, latex=True) for c in cells)]) + " \\\\"
            if index + 1 < len(self.rows):  # the paper's rules: one between rows, two above the mean
                line += " \\hline\\hline" if self.rows[index + 1][0] == MEAN_ROW else " \\hline"
            lines.append(line)
        lines.append("\\end{tabular}")
        notes = [f"% {note}" for note in (self.title, *self.notes)]
        return "\n".join(["% needs \\usepackage{multirow}", *notes, *lines]) + "\n"


def _tex(text: str) -> str:
    specials = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_"}
    specials.update({"{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"})
    return "".join(specials.get(ch, ch) for ch in text)


def _cell(cell, latex: bool) -> str:
    if cell[0] == "p":
        return format_p(cell[1], latex)
    mean, sd, decimals = cell
    if math.isnan(mean):
        return "--" if latex else "–"
    text = _fixed(mean, decimals) if math.isnan(sd) else f"{_fixed(mean, decimals)} {PM[latex]} {_fixed(sd, decimals)}"
    return f"${text}$" if latex else text


PM = {True: "\\pm", False: "±"}


def _fixed(value: float, decimals: int) -> str:
    """`value` with `decimals` decimals, without the sign of a value that rounds to zero ("-0")."""
    text = f"{value:.{decimals}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text


def format_p(p_value: float, latex: bool = False) -> str:
    """'<0.001', '0.021' or 'n/a'; bold below the significance threshold (the paper's p = 0.05)."""
    if math.isnan(p_value):
        return "n/a"
    text = ("$<$0.001" if latex else "<0.001") if p_value < 0.001 else f"{p_value:.3f}"
    if p_value < SIGNIFICANCE:
        return f"\\textbf{{{text}}}" if latex else f"**{text}**"
    return text


def _label(group: str) -> str:
    return MEAN_ROW if group == "all" else group


def result_table(
    records_by_agent: dict[str, list[dict]],
    by: str = "task",
    tests: dict[str, dict[str, dict]] | None = None,
    compared: tuple[str, str] | None = None,
    notes: list[str] | None = None,
    title: str = "",
) -> Table:
    """The Table 2 layout for every agent, with the p-value columns of `tests` (a `paired_tests` result)."""
    summaries = {agent: summarise(records, by) for agent, records in records_by_agent.items()}
    groups = [g for g in next(iter(summaries.values())) if g != "all"] + ["all"]
    table_groups = [(agent, [c[0] for c in AGENT_COLUMNS]) for agent in summaries]
    if tests is not None:
        if compared is None:
            raise ValueError("result_table: tests given without the compared pair of agents")
        table_groups.append(("p", [c[0].split(" (")[0] for c in AGENT_COLUMNS]))
    rows = []
    for group in groups:
        cells: list = []
        for summary in summaries.values():
            metrics = summary.get(group)
            for _, key, scale, decimals in AGENT_COLUMNS:
                value = metrics[key] * scale if metrics else math.nan
                sd = metrics[f"{key}_sd"] * scale if metrics else math.nan
                cells.append((value, sd, decimals))
        if tests is not None:
            cells += [("p", tests[group][metric]["p_value"] if group in tests else math.nan) for metric in TESTED]
        rows.append((_label(group), cells))
    heading = "Task" if by == "task" else "Patient"
    return Table(title or f"Results per {heading.lower()}", heading, table_groups, rows, list(notes or []))


def summary_csv(records_by_agent: dict[str, list[dict]], by: str = "task") -> str:
    """The unrounded numbers behind `result_table`: one row per (group, agent)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([by, "agent", *(name for name, _, _ in CSV_COLUMNS)])
    for agent, records in records_by_agent.items():
        summary = summarise(records, by)
        for group in [g for g in summary if g != "all"] + ["all"]:
            values = [repr(summary[group][key] * scale) for _, key, scale in CSV_COLUMNS]
            writer.writerow([_label(group), agent, *values])
    return out.getvalue()


def p_values_csv(tests_by_pair: dict[tuple[str, str], dict[str, dict[str, dict[str, dict]]]]) -> str:
    """Every paired test: {(agent a, agent b): {grouping: paired_tests result}} as CSV rows."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(P_VALUE_FIELDS)
    for (agent_a, agent_b), by_grouping in tests_by_pair.items():
        for grouping, tests in by_grouping.items():
            for group in [g for g in tests if g != "all"] + ["all"]:
                for metric, result in tests[group].items():
                    numbers = [repr(result[k]) for k in ("pairs", "mean_difference", "t_statistic", "p_value")]
                    writer.writerow([grouping, _label(group), agent_a, agent_b, metric, *numbers])
    return out.getvalue()


def failure_rows(records_by_agent: dict[str, list[dict]], vessel_names: dict[str, tuple[str, ...]]) -> list[dict]:
    """Per agent and task (and all tasks): how the episodes ended (`envs.outcomes.OUTCOMES`, as shares)
    and the vessel failed episodes most often ended in off the route ("wrong_branch"), named with
    `vessel_names` {patient label: the patient's vessel names}. Records from before the outcome
    classes give NaN shares."""
    rows = []
    for agent, records in records_by_agent.items():
        groups = group_records(records, "task")
        for task, group in [*((t, g) for t, g in groups.items() if t != "all"), ("all", groups["all"])]:
            known = [r for r in group if math.isfinite(float(r.get("episode_outcome", math.nan)))]
            row = {"agent": agent, "task": MEAN_ROW if task == "all" else task, "episodes": len(group)}
            for code, name in enumerate(OUTCOMES):
                share = sum(int(r["episode_outcome"]) == code for r in known) / len(known) if known else math.nan
                row[name] = share
            wrong = Counter(
                _vessel(vessel_names, r["patient"], r["episode_end_vessel"])
                for r in known
                if int(r["episode_outcome"]) == OUTCOMES.index("wrong_branch")
            )
            row["wrong_branch_mostly"] = wrong.most_common(1)[0][0] if wrong else ""
            rows.append(row)
    return rows


def _vessel(vessel_names: dict[str, tuple[str, ...]], patient: str, index: float) -> str:
    names = vessel_names.get(patient, ())
    return names[int(index)] if 0 <= int(index) < len(names) else f"vessel {int(index)}"


def failures_markdown(rows: list[dict], title: str) -> str:
    """`failure_rows` as a markdown table, shares in percent."""
    header = ["Agent", "Task", "Episodes", *OUTCOMES, "wrong branch (most often)"]
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        shares = [("n/a" if not math.isfinite(row[name]) else f"{100 * row[name]:.0f}") for name in OUTCOMES]
        cells = [row["agent"], row["task"], str(row["episodes"]), *shares, row["wrong_branch_mostly"]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def failures_csv(rows: list[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]) if rows else ["agent"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()
