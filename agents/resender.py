"""What a sensor said last, to say again in lockstep when it may have been lost (sans-IO).

Every put while the router is away is lost; the world sends a tick again while it waits for
its control, and a phase that hears nothing for a while says its frame again. Told the sensor's
state, it answers what to send again; the actor only sends it."""

from __future__ import annotations

from coopsense.agents.nodes import Phase, SensorState
from coopsense.protocol.frames import ControlMsg, WireMessage


class Resender:
    """Lockstep: what a sensor said last, to say again when it may have been lost (every put
    while the router is away is). Its control of a tick goes again when the world sends that
    tick again (it does while it waits for the control); the frame of the phase in hand goes
    again after each of the actor's resend periods of silence (a radio that never had it takes
    it; one that had it and delivered the round gives the sender its share again)."""

    def __init__(self) -> None:
        self.control: ControlMsg | None = None
        self.frame: WireMessage | None = None  # the Beacon or RoundFrame of the phase in hand

    def note(self, messages: list[WireMessage]) -> None:
        for m in messages:
            if isinstance(m, ControlMsg):
                self.control = m
            else:
                self.frame = m

    def on_tick_again(self, node: SensorState, tick: int) -> list[WireMessage]:
        """The world sent a tick this sensor has (done, or in hand) again."""
        out: list[WireMessage] = []
        if self.control is not None and self.control.tick == tick:
            out.append(self.control)
        return out + self.on_silence(node)

    def on_silence(self, node: SensorState) -> list[WireMessage]:
        """Nothing came for a while in the phase in hand: its frame again."""
        frame = self.frame
        if node.phase is Phase.IDLE or frame is None:
            return []
        if (frame.tick, getattr(frame, "round", 0)) != (node.tick, node.round):
            return []
        return [frame]
