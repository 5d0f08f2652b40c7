"""What a sensor said last, to say again in lockstep when it may have been lost (sans-IO).

Every put while the router is away is lost; the world sends a tick again while it waits for
its control, and a phase that hears nothing for a while says its frame again. Told the sensor's
state, it answers what to send again; the host only sends it."""

from __future__ import annotations

from dataclasses import dataclass

from coopsense.agents.nodes import Phase, SensorState


@dataclass(frozen=True)
class Said:
    """One message a sensor said, as sent: what it is for and its bytes."""

    tick: int
    round: int
    data: bytes


def news_to(node: SensorState, tick: int, round_: int | None = None) -> bool:
    """Whether a tick (`round_` None) or a round's delivery is news to the sensor's phase in
    hand, so that the phase has heard something (its silence, after which it says its frame
    again, starts over): a tick that starts an idle sensor's next one, or the delivery of the
    phase it is in. A tick it has already (done, in hand, or waiting behind the one it runs)
    or a delivery of another phase is not. Counted as heard, the world's copies of a tick,
    sent every second while it waits for a control, kept a sensor whose frame was lost (a
    router restarting) from ever saying it again: its round never ended, nor its tick."""
    if round_ is None:
        return node.phase is Phase.IDLE and tick > node.completed_tick
    return node.phase is not Phase.IDLE and (tick, round_) == (node.tick, node.round)


class Resender:
    """Lockstep: what a sensor said last, to say again when it may have been lost (every put
    while the router is away is). Its control of a tick goes again when the world sends that
    tick again (it does while it waits for the control); the frame of the phase in hand goes
    again after each of the host's resend periods of silence (a radio that never had it takes
    it; one that had it and delivered the round gives the sender its share again)."""

    def __init__(self) -> None:
        self.control: Said | None = None
        self.frame: Said | None = None  # the beacon or round frame of the phase in hand

    def note_control(self, said: Said) -> None:
        self.control = said

    def note_frame(self, said: Said) -> None:
        self.frame = said

    def on_tick_again(self, node: SensorState, tick: int) -> tuple[list[bytes], list[bytes]]:
        """The world sent a tick this sensor has (done, or in hand) again: (controls, frames)
        to say again."""
        controls = [self.control.data] if self.control and self.control.tick == tick else []
        return controls, self.on_silence(node)

    def on_silence(self, node: SensorState) -> list[bytes]:
        """Nothing came for a while in the phase in hand: its frame again."""
        frame = self.frame
        if node.phase is Phase.IDLE or frame is None:
            return []
        if (frame.tick, frame.round) != (node.tick, node.round):
            return []
        return [frame.data]
