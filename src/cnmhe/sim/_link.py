"""The radio link between the off-board 50 Hz side and the on-board loop: latency and loss.

One call of `link_step` is one 50 Hz frame. A packet sent in frame k reaches the receiver in frame
k + latency_frames unless it was lost when it was sent (probability loss_prob, decided by a uniform
draw of the caller). When the packet due in a frame was lost, the receiver keeps the last packet it
received and reports `received=False`. In the first latency_frames frames nothing has arrived yet:
the receiver holds the packet given to `link_init` with `received=False`.

The in-flight packets live in a fixed-shape ring buffer (one slot per frame of latency), so any
pytree of arrays can travel and the step stays jit and vmap friendly. Use one link per direction
(uplink: estimates and setpoints; downlink: measurements).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Bool, Float, Int

Packet = Any  # a pytree of arrays with fixed shapes


def _as_float(x) -> Array:
    return jnp.asarray(x, dtype=float)


class LinkConfig(eqx.Module):
    """Latency (whole 50 Hz frames) and loss probability of one direction of the link.

    Attributes:
        latency_frames: static int >= 0, frames between sending and receiving a packet.
        loss_prob: () probability in [0, 1) that a packet is lost (an array leaf, so flights in a
            batch can differ).
    """

    latency_frames: int = eqx.field(static=True, default=1)
    loss_prob: Float[Array, ""] = eqx.field(converter=_as_float, default=0.0)

    def __check_init__(self):
        n = self.latency_frames
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"LinkConfig.latency_frames must be an int >= 0, got {n!r}")
        if not isinstance(self.loss_prob, jax.core.Tracer):
            p = np.asarray(self.loss_prob)
            if p.shape != () or not np.isfinite(p) or not 0.0 <= p < 1.0:
                raise ValueError(f"LinkConfig.loss_prob must be a scalar in [0, 1), "
                                 f"got {p.tolist()!r}")

    @classmethod
    def from_seconds(cls, latency_s: float, loss_prob: float = 0.0,
                     frame_dt: float = 0.02) -> LinkConfig:
        """Link with a latency given in seconds, rounded to the nearest whole frame.

        The link runs on the frame clock, so latency is quantised: latency_frames =
        floor(latency_s / frame_dt + 1/2) (halves round up), an error of at most frame_dt / 2
        (10 ms at 50 Hz). A radio round trip of a few milliseconds therefore becomes 0 frames.
        """
        if not np.isfinite(frame_dt) or frame_dt <= 0:
            raise ValueError(f"LinkConfig.from_seconds: frame_dt must be > 0 s, got {frame_dt!r}")
        if not np.isfinite(latency_s) or latency_s < 0:
            raise ValueError(f"LinkConfig.from_seconds: latency_s must be >= 0 s, "
                             f"got {latency_s!r}")
        # The small epsilon keeps 0.03 / 0.02 = 1.4999999999999998 rounding up to 2, as written.
        frames = int(np.floor(latency_s / frame_dt + 0.5 + 1e-9))
        return cls(latency_frames=frames, loss_prob=loss_prob)


class LinkQueue(NamedTuple):
    """State of one link direction.

    Attributes:
        packets: the in-flight packets, each leaf with a leading axis of latency_frames.
        sent_ok: (latency_frames,) False where the packet in that slot was lost at sending.
        head: () int, slot of the oldest packet (the one due in the next frame).
        last: the last packet the receiver got (what it holds when one is lost).
    """

    packets: Packet
    sent_ok: Bool[Array, " latency_frames"]
    head: Int[Array, ""]
    last: Packet


def link_init(cfg: LinkConfig, packet: Packet) -> LinkQueue:
    """Empty link: nothing in flight yet; `packet` is the receiver's initial hold value and the
    template (shapes, dtypes) of every packet that will travel."""
    packet = jax.tree.map(jnp.asarray, packet)
    n = cfg.latency_frames
    packets = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), packet)
    # Slots start as "lost", so the first latency_frames frames report received=False.
    return LinkQueue(packets, jnp.zeros(n, dtype=bool), jnp.asarray(0, dtype=jnp.int32), packet)


def link_step(
    cfg: LinkConfig,
    queue: LinkQueue,
    packet_in: Packet,
    u_loss: Float[Array, ""],
) -> tuple[LinkQueue, Packet, Bool[Array, ""]]:
    """Send `packet_in` and deliver the packet sent latency_frames frames ago.

    Args:
        cfg: the link configuration.
        queue: from `link_init` or the previous frame.
        packet_in: the packet sent this frame (same structure as the init packet).
        u_loss: () uniform draw in [0, 1) from the caller; the packet is lost if u_loss < loss_prob.

    Returns:
        (new queue, packet the receiver holds now, received: True if it arrived this frame).
    """
    packet_in = jax.tree.map(jnp.asarray, packet_in)
    ok_now = jnp.asarray(u_loss) >= cfg.loss_prob
    n = cfg.latency_frames
    if n == 0:
        due, received = packet_in, ok_now
        packets, sent_ok, head = queue.packets, queue.sent_ok, queue.head
    else:
        h = queue.head
        due = jax.tree.map(lambda b: b[h], queue.packets)
        received = queue.sent_ok[h]
        # The slot just read is the one the new packet takes: it is due again in n frames.
        packets = jax.tree.map(lambda b, x: b.at[h].set(x), queue.packets, packet_in)
        sent_ok = queue.sent_ok.at[h].set(ok_now)
        head = jnp.remainder(h + 1, n).astype(queue.head.dtype)
    out = jax.tree.map(lambda d, last: jnp.where(received, d, last), due, queue.last)
    return LinkQueue(packets, sent_ok, head, out), out, received
