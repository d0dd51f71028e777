"""The simulator's control requests (`ControlRequest` on keys.sim_control), a part of `services.sim.core.SimCore`.

reset, pause, resume, step (N steps while paused), speed, status; a request that cannot be
honoured gets ``ok=False`` and a message saying why, and changes nothing.
"""

from __future__ import annotations

import math

from common.contract.messages import ControlReply, ControlRequest


class SimControl:
    """The control operations of `SimCore` (a mixin: they act on the core's episode and clock)."""

    def control(self, request: ControlRequest) -> ControlReply:
        """Apply one control request; a refusal changes nothing and says why."""
        op = self._control_ops.get(request.op)
        ok, message = op(request) if op is not None else (False, f"unknown op {request.op!r}")
        if not ok:
            self.counters["refused_controls"] += 1
            self.last_refusal = message
        return ControlReply(ok=ok, message=message, state=self.episode_state())

    def _answer_control(self, request: ControlRequest | None, now: float) -> ControlReply:
        if request is None:
            return ControlReply(ok=False, message="empty request: send a ControlRequest", state=self.episode_state())
        return self.control(request)

    def _op_reset(self, r: ControlRequest) -> tuple[bool, str]:
        return self.reset(r.origin, r.x, r.y, r.theta, seed=r.seed, setup=r.setup, mode=r.mode, timeout=r.timeout)

    def _op_pause(self, r: ControlRequest) -> tuple[bool, str]:
        if self.phase != "running":
            return False, f"cannot pause: the episode is {self.phase}"
        self.phase = "paused"
        self._state_changed = True
        self._pending[self.keys.episode_state] = self.episode_state()
        return True, "paused"

    def _op_resume(self, r: ControlRequest) -> tuple[bool, str]:
        if self.phase != "paused":
            return False, f"cannot resume: the episode is {self.phase}"
        self.phase = "running"
        self._state_changed = True
        return True, "running"

    def _op_step(self, r: ControlRequest) -> tuple[bool, str]:
        if self.phase != "paused":
            return False, f"step needs a paused episode (it is {self.phase}); pause first"
        if not 1 <= r.steps <= 100_000:
            return False, f"steps must be 1..100000, got {r.steps}"
        self.phase = "running"
        for _ in range(r.steps):
            self.step()
            if self.phase != "running":
                break
        if self.phase == "running":
            self.phase = "paused"
        self._state_changed = True
        return True, f"stepped to t = {self.t:.3f} s"

    def _op_speed(self, r: ControlRequest) -> tuple[bool, str]:
        if not (math.isfinite(r.speed) and 0 <= r.speed <= 1000):
            return False, f"speed must be in [0, 1000] (0 = lockstep), got {r.speed!r}"
        self.speed = float(r.speed)
        return True, "lockstep" if self.speed == 0 else f"speed x{self.speed:g}"
