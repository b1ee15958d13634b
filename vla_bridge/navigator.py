"""The navigator interface: any model or baseline the benchmark can put on the robot."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

from vla_bridge.actions import NavAction
from vla_bridge.observation import Observation


class Navigator(ABC):
    #: set True by navigators (the oracle) that read `Observation.privileged`; the engine passes it only then
    needs_privileged: bool = False

    def reset(self, instruction: str) -> None:  # noqa: B027 - optional hook, most navigators are stateless
        """Start a new episode."""

    @abstractmethod
    def act(self, observation: Observation) -> NavAction: ...

    def act_batch(self, observations: Sequence[Observation]) -> list[NavAction]:
        """Several episodes at once (servers batch concurrent requests through this)."""
        return [self.act(o) for o in observations]

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release processes, sockets, GPU memory."""

    def __enter__(self) -> Navigator:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
