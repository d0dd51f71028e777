"""Which episode a service's state belongs to, and when an `EpisodeState` really ends it.

A service that keeps state per episode (the explorer's belief, the tracker's tracks, the planner's
path, the HMI's and the participant's instructions) must drop it when a new episode starts, and
never because of one message that merely names another episode: an idle simulator that came back
after a crash, a late message of an earlier episode, a second simulator on the same namespace,
or a forged one. `EpisodeWatch.update` says which it is::

    watch = EpisodeWatch()                      # or EpisodeWatch(restored_id) after a restart
    verdict = watch.update(msg)                 # "same", "new" (drop the old state) or "ignored"

Episode ids carry their simulator run (`EpisodeState.run_id`, `number`). The rules:

* an idle simulator has no episode: its state is ignored (it ends nothing);
* the current episode's own messages are "same" (its phase, e.g. finished, is the caller's to read);
* nothing yet (a fresh service): the first running, paused or finished episode is "new";
* the same run, a higher number: the simulator moved on, "new"; a lower number is a late message
  (episodes made by hand, without numbers, are told apart by their ids alone);
* another run: "new" once the current episode is known to be over (it finished, or this service
  was restored from disk and has not heard its run since), or once `TAKEOVER` consecutive
  messages of that run came with none of the current run between them (the old simulator is gone
  and another one runs); otherwise "ignored": the current run is still alive.

``counters`` count what was ignored and why (``episode_idle``, ``episode_late``, ``episode_foreign``).
`episode_lost` tells a runner waiting for an episode (the demo, live experiments) that it will
never finish normally.
"""

from __future__ import annotations

from collections import Counter

from common.contract.messages import EpisodeState

TAKEOVER = 2  # consecutive messages of another run that replace a run not heard from meanwhile


class EpisodeWatch:
    """The episode the caller's state belongs to (see the module docstring)."""

    def __init__(self, episode_id: str = "", restored: bool = False):
        """``restored``: the state was read from disk, its run not heard since (another run may take over at once)."""
        self.episode_id = episode_id
        self.run_id: str | None = None  # known once a message of the current episode arrived
        self.number = 0
        self.over = restored
        self.counters: Counter = Counter()
        self._challenger: tuple[str, int] | None = None  # another run's (id, messages in a row)

    def update(self, msg: EpisodeState) -> str:
        """'same', 'new' (the caller drops its old state and takes msg's episode) or 'ignored'."""
        if msg.phase == "idle" or not msg.episode_id:
            self.counters["episode_idle"] += 1
            return "ignored"
        if msg.episode_id == self.episode_id:
            self.run_id, self.number = msg.run_id, msg.number
            self.over = msg.phase == "finished"
            self._challenger = None
            return "same"
        if not self.episode_id:
            return self._adopt(msg)
        if self.run_id is not None and msg.run_id == self.run_id:
            self._challenger = None
            if msg.number > self.number or msg.number == self.number == 0:
                return self._adopt(msg)
            self.counters["episode_late"] += 1
            return "ignored"
        if self.over:
            return self._adopt(msg)
        seen = self._challenger[1] + 1 if self._challenger and self._challenger[0] == msg.run_id else 1
        self._challenger = (msg.run_id, seen)
        if seen >= TAKEOVER:
            return self._adopt(msg)
        self.counters["episode_foreign"] += 1
        return "ignored"

    def _adopt(self, msg: EpisodeState) -> str:
        self.episode_id, self.run_id, self.number = msg.episode_id, msg.run_id, msg.number
        self.over = msg.phase == "finished"
        self._challenger = None
        self.counters["episodes"] += 1
        return "new"


def episode_lost(state: EpisodeState, episode_id: str) -> str:
    """Why the episode a runner waits for will never finish normally, from the simulator's latest state
    ('' while it may): ended as aborted, or the simulator came back without it. Call it only once
    the episode has been seen (states from before its reset name no episode or another one)."""
    if state.episode_id == episode_id:
        return state.ended if state.ended.startswith("aborted") else ""
    if state.phase == "idle":
        return "the simulator came back idle: it lost the episode"
    return f"the simulator runs another episode ({state.episode_id})"
