"""The report's team tables (issue 19): each team against one robot alone, per origin, and each agent's share.

For a team setup (`Setup.robots` > 1 or `Setup.people` > 1) and an origin, over the seeds both
the team and ``robot_only`` ran (paired):

    ratio = mean t90(team) / mean t90(robot_only)          t90: the team's time to 90 % coverage

(the issue's target for ``robots2``: ratio <= 0.6), and the mean first-seen share of every agent
(``agent_contributions``: r1, r2, ..., h1, ...; ties at the start count for each agent)::

    lines = team_tables(rows)      # [] when no team ran
"""

from __future__ import annotations

import math

from experiments import metrics
from experiments.setups import SETUPS

BASELINE = "robot_only"


def _shares(text) -> dict[str, float]:
    if not isinstance(text, str) or not text:
        return {}
    return {agent: float(value) for agent, value in (part.split("=") for part in text.split(";"))}


def _fmt(value: float, digits: int = 1) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "–"


def team_tables(rows: list[dict]) -> list[str]:
    teams = [s for s in dict.fromkeys(r["setup"] for r in rows)
             if s in SETUPS and (SETUPS[s].robots > 1 or SETUPS[s].people > 1)]
    if not teams:
        return []
    alone = {(r["origin"], r["seed"]): r for r in rows if r["setup"] == BASELINE}
    lines = [f"| setup | origin | paired seeds | t 90 % team (s) | t 90 % {BASELINE} (s) | ratio | first-seen share per agent (%) |",
             "|---|---|---|---|---|---|---|"]
    for setup in teams:
        for origin in sorted({r["origin"] for r in rows if r["setup"] == setup}):
            chosen = [r for r in rows if r["setup"] == setup and r["origin"] == origin]
            paired = [(r, alone[(origin, r["seed"])]) for r in chosen if (origin, r["seed"]) in alone]
            team_t = metrics.summary(r["time_to_90"] for r in chosen)["mean"]
            if paired:
                mean_team = metrics.summary(t["time_to_90"] for t, _ in paired)["mean"]
                mean_one = metrics.summary(o["time_to_90"] for _, o in paired)["mean"]
                ratio = mean_team / mean_one if mean_one > 0 else math.nan
            else:
                mean_one = ratio = math.nan
            agents: dict[str, list[float]] = {}
            for r in chosen:
                for agent, share in _shares(r.get("agent_contributions")).items():
                    agents.setdefault(agent, []).append(share)
            shares = ", ".join(f"{a} {_fmt(100 * sum(v) / len(v))}" for a, v in agents.items()) or "–"
            lines.append(f"| {setup} | {origin} | {len(paired)} | {_fmt(team_t)} | {_fmt(mean_one)} | {_fmt(ratio, 2)} "
                         f"| {shares} |")
    return lines
