"""The calibration of the robot's belief of the person's search, scored by the experiment only (issue 14).

Every ``experiment.belief_period`` s of an episode the explorer's q_h (`ExplorerCore.partner_searched`:
1 where it saw the person see or was told "I've been here", else its prediction) is compared with
the simulator's truth h(c) = 1 once c has been in obs(person), whoever saw it first:

    Brier(t) = mean over the cells the robot has not observed of (q_h(c) − h(c))²
    brier    = mean over the samples of Brier(t)

Only the cells the robot has not seen count: elsewhere the reward's belief is 0 whatever q_h says.
Two baselines are scored on the same samples: ``brier_seen_only`` (q_h = the certain part only:
the paper's seen-only belief) and, when the explorer runs with ``theory_of_mind``,
``brier_isotropic``: a second explorer core, fed the same messages by a tap and never heard by
anyone, whose predictor walks at the same speed with every preference weight 0 (an isotropic
diffusion at walking speed). Skill against a baseline is 1 − brier/brier_baseline. Nothing here is
fed back to the episode's cores.

    score = BeliefScore(cores, cfg, search, keys)    # None-safe: no explorer or no person scores nothing
    runner.taps.append(score.tap)
    score.sample(sim.truth_snapshot())               # when score.due(elapsed)
    row.update(score.row())                          # brier, brier_seen_only, brier_isotropic
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.contract.messages import EXPLORED_BY_ROBOT, SEEN_BY_PERSON

# The isotropic baseline: the predictor with no preference, only its noise (a random walk at walking speed).
ISOTROPIC = {"tom_w_gain": 0.0, "tom_w_heading": 0.0, "tom_w_frontier": 0.0, "tom_w_goal": 0.0, "tom_noise": 1.0}
FIELDS = ("brier", "brier_seen_only", "brier_isotropic")


class BeliefScore:
    """Brier scores of the explorer's q_h against the truth, sampled through an episode."""

    def __init__(self, cores: dict[str, Any], cfg: dict, search, keys):
        self.explorer = cores.get("explorer") if "person" in cores else None
        self.period = float(cfg["experiment"]["belief_period"])
        self.next_t = self.period
        self.samples: dict[str, list[float]] = {name: [] for name in FIELDS}
        self.shadow = None
        if self.explorer is not None and cfg["explorer"]["theory_of_mind"]:
            from services.explorer.core import ExplorerCore

            self.shadow = ExplorerCore(search, keys, {**cfg["explorer"], **ISOTROPIC}, cfg["search"])
            self._shadow_keys = {s.key for s in self.shadow.subscriptions}

    def tap(self, key: str, msg: Any, now: float) -> None:
        if self.shadow is not None and key in self._shadow_keys:
            self.shadow.on_message(key, msg, now)  # its outputs go nowhere: a baseline, not a participant

    def due(self, elapsed: float) -> bool:
        return self.explorer is not None and elapsed >= self.next_t - 1e-9

    def sample(self, snapshot) -> None:
        self.next_t += self.period
        unobserved = (self.explorer.explored & EXPLORED_BY_ROBOT) == 0
        if not unobserved.any():
            return
        truth = ((snapshot.explored & SEEN_BY_PERSON) != 0)[unobserved]
        beliefs = {"brier": self.explorer.partner_searched(),
                   "brier_seen_only": self.explorer.partner_searched(certain_only=True)}
        if self.shadow is not None:
            beliefs["brier_isotropic"] = self.shadow.partner_searched()
        for name, q in beliefs.items():
            self.samples[name].append(float(np.mean((q[unobserved] - truth) ** 2)))

    def row(self) -> dict[str, float]:
        return {name: float(np.mean(v)) if v else math.nan for name, v in self.samples.items()}
