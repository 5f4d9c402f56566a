"""How a policy server makes itself known: a liveliness token ``umi/policy/<name>`` (robots follow it by name
and notice when it goes) and its PolicyInfo on ``policy/info`` once a second (what `umi policy list` shows)."""

from __future__ import annotations

from umi_core import msgs
from umi_core.streams import POLICY_TOKEN


class Announcement:
    def __init__(self, bus, name: str, info: msgs.PolicyInfo):
        self.info = info
        self.info.name, self.info.host = name, bus.host
        self._token = bus.session.liveliness().declare_token(POLICY_TOKEN.format(name=name))
        self._pub = bus.publisher("policy/info", name=name)
        self._last_s = float("-inf")

    def tick(self, now_s: float, period_s: float = 1.0) -> None:
        """Publish the info if ``period_s`` has passed since the last time (call it from the service's loop)."""
        if now_s - self._last_s >= period_s:
            self._pub.publish(self.info)
            self._last_s = now_s

    def close(self) -> None:
        self._token.undeclare()
