"""Which policy server the WBC follows: the selection, its liveness, and failover.

Policy servers announce themselves with a liveliness token ``umi/policy/<name>`` (umi_policy.server and the
replay policy). The WBC follows one of them, by name (its trajectories' ``policy_id``), or any when none is
selected. `umi policy use NAME` changes the selection while the robot runs (the queryable ``wbc/policy``);
the next chunk of the new server is blended in like any new chunk (the WBC's smoothing_s).

The selected server is lost when its token goes away or when no chunk of it has come for ``timeout_s``. The
WBC then holds (the target frozen where it is) and, when a fallback is configured and alive, selects it.
"""

from __future__ import annotations

import threading
import time

import zenoh

from umi_core import msgs
from umi_core.streams import POLICY_TOKEN


class PolicySelector:
    def __init__(self, bus, selected: str = "", fallback: str | None = None, timeout_s: float = 1.0,
                 on_event=None):
        self.selected, self.fallback, self.timeout_s = selected, fallback or "", timeout_s
        self._event = on_event or (lambda _text: None)
        self._lock = threading.Lock()
        self.live: set[str] = set()
        self._last_chunk_s = time.monotonic()
        self._lost_token = False
        self.losses = self.failovers = self.swaps = 0
        self._prefix = POLICY_TOKEN.format(name="")  # token key = prefix + server name
        self._sub = bus.session.liveliness().declare_subscriber(POLICY_TOKEN.format(name="*"), self._on_token,
                                                                history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)[len(self._prefix):]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.live.add(name)
            else:
                self.live.discard(name)
                if name == self.selected:
                    self._lost_token = True

    # --- called by the WBC -----------------------------------------------------------------------------------
    def accept(self, policy_id: str) -> bool:
        """Whether a chunk of ``policy_id`` is followed (Zenoh's thread); counts it as the selected's sign of
        life."""
        with self._lock:
            if self.selected and policy_id != self.selected:
                return False
            self._last_chunk_s = time.monotonic()
            return True

    def lost(self) -> str | None:
        """Why the selected server counts as lost now (None: it does not, or none is selected)."""
        with self._lock:
            if not self.selected:
                return None
            if self._lost_token:
                return f"policy server {self.selected!r} is gone (its liveliness token was withdrawn)"
            age = time.monotonic() - self._last_chunk_s
            if age > self.timeout_s:
                return f"no trajectory from policy server {self.selected!r} for {age:.1f} s"
            return None

    def fail_over(self) -> str | None:
        """After a loss: select the fallback if it is configured and alive; returns its name, or None (and the
        lost server stays selected: its chunks are followed again if it comes back)."""
        with self._lock:
            self._lost_token = False
            self._last_chunk_s = time.monotonic()  # a fresh grace period, for the fallback or a comeback
            self.losses += 1
            if self.fallback and self.fallback != self.selected and self.fallback in self.live:
                self.selected = self.fallback
                self.failovers += 1
                return self.selected
            return None

    def request(self, req: msgs.PolicySelect) -> msgs.PolicySelection:
        """The ``wbc/policy`` queryable (Zenoh's thread)."""
        with self._lock:
            previous = self.selected
            reply = msgs.PolicySelection(previous=previous, fallback=self.fallback, accepted=True)
            if req.name and req.name != previous:
                if req.name not in self.live:
                    reply.accepted = False
                    reply.reason = (f"no live policy server named {req.name!r} (live: "
                                    f"{', '.join(sorted(self.live)) or 'none'})")
                else:
                    self.selected = req.name
                    self._lost_token = False
                    self._last_chunk_s = time.monotonic()  # the new server's grace period
                    self.swaps += 1
            reply.selected = self.selected
            reply.live.extend(sorted(self.live))
        if reply.accepted and self.selected != previous:
            self._event(f"policy selected: {previous or 'any'} -> {self.selected}")
        return reply

    def close(self) -> None:
        self._sub.undeclare()
