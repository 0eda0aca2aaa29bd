"""The radio link between the off-board 50 Hz side and the on-board loop: latency and loss.

One call of `link_step` is one 50 Hz frame. A packet sent in frame k reaches the receiver in frame
k + latency_frames unless it was lost when it was sent (probability loss_prob, decided by a uniform
draw of the caller). When the packet due in a frame was lost, the receiver keeps the last packet it
received and reports `received=False`. In the first latency_frames frames nothing has arrived yet:
the receiver holds the packet given to `link_init` with `received=False`.

Latency and loss are data, not structure: both are array leaves of `LinkConfig`, so flights of
any latency up to the cap and any loss share one compiled loop. The in-flight packets live in a
ring buffer of a static size, max_latency_frames + 1 slots (default cap MAX_LATENCY_FRAMES = 64
frames, 1.28 s at 50 Hz; a larger cap is a new static structure, one more compile). Frame k
writes its packet into slot k mod (cap + 1) and reads slot (k - latency) mod (cap + 1), so any
pytree of arrays can travel and the step stays jit and vmap friendly. Use one link per direction
(uplink: estimates and setpoints; downlink: measurements).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Bool, Float, Int, as_float

Packet = Any  # a pytree of arrays with fixed shapes

# The ring buffer's default capacity: 64 frames = 1.28 s at 50 Hz, beyond any radio link a
# closed loop can fly with (1 s each way already costs about 0.3 m of RMSE APE on a figure-8).
MAX_LATENCY_FRAMES = 64


def _as_frames(n) -> Array:
    """A whole number of frames as an int32 array; a float, bool or non-scalar is refused here,
    before the conversion would hide it (a traced value, inside jit or vmap, is only cast)."""
    if isinstance(n, jax.core.Tracer):
        return n.astype(jnp.int32)
    a = np.asarray(n)
    if isinstance(n, bool) or a.shape != () or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"LinkConfig.latency_frames must be an int >= 0, got {n!r}")
    return jnp.asarray(a, dtype=jnp.int32)


class LinkConfig(eqx.Module):
    """Latency (whole 50 Hz frames) and loss probability of one direction of the link.

    Attributes:
        latency_frames: () int32 in [0, max_latency_frames], frames between sending and
            receiving a packet (an array leaf: a new latency reuses the compiled loop).
        loss_prob: () probability in [0, 1) that a packet is lost (an array leaf, so flights in a
            batch can differ).
        max_latency_frames: static int >= 0, the largest latency the ring buffer holds.
    """

    latency_frames: Int[Array, ""] = eqx.field(converter=_as_frames, default=1)
    loss_prob: Float[Array, ""] = eqx.field(converter=as_float, default=0.0)
    max_latency_frames: int = eqx.field(static=True, default=MAX_LATENCY_FRAMES)

    def __check_init__(self):
        cap = self.max_latency_frames
        if isinstance(cap, bool) or not isinstance(cap, int | np.integer) or cap < 0:
            raise ValueError(f"LinkConfig.max_latency_frames must be an int >= 0, got {cap!r}")
        if not isinstance(self.latency_frames, jax.core.Tracer):
            n = int(self.latency_frames)
            if n < 0:
                raise ValueError(f"LinkConfig.latency_frames must be an int >= 0, got {n}")
            if n > cap:
                raise ValueError(
                    f"LinkConfig.latency_frames = {n} ({0.02 * n:.2f} s at 50 Hz) is beyond "
                    f"max_latency_frames = {cap} ({0.02 * cap:.2f} s), the size of the link's "
                    "ring buffer; pass a larger max_latency_frames (a new size compiles the "
                    "loop once more)")
        if not isinstance(self.loss_prob, jax.core.Tracer):
            p = np.asarray(self.loss_prob)
            if p.shape != () or not np.isfinite(p) or not 0.0 <= p < 1.0:
                raise ValueError(f"LinkConfig.loss_prob must be a scalar in [0, 1), "
                                 f"got {p.tolist()!r}")

    @classmethod
    def from_seconds(cls, latency_s: float, loss_prob: float = 0.0, frame_dt: float = 0.02,
                     max_latency_frames: int = MAX_LATENCY_FRAMES) -> LinkConfig:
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
        return cls(latency_frames=frames, loss_prob=loss_prob,
                   max_latency_frames=max_latency_frames)


class LinkQueue(NamedTuple):
    """State of one link direction.

    Attributes:
        packets: the ring buffer, each leaf with a leading axis of max_latency_frames + 1 slots.
        sent_ok: (slots,) False where the packet in that slot was lost at sending, or where
            nothing has been sent yet.
        head: () int32, the slot the next packet is written to (frames sent mod slots).
        last: the last packet the receiver got (what it holds when one is lost).
    """

    packets: Packet
    sent_ok: Bool[Array, " slots"]
    head: Int[Array, ""]
    last: Packet


def link_init(cfg: LinkConfig, packet: Packet) -> LinkQueue:
    """Empty link: nothing in flight yet; `packet` is the receiver's initial hold value and the
    template (shapes, dtypes) of every packet that will travel."""
    packet = jax.tree.map(jnp.asarray, packet)
    n = cfg.max_latency_frames + 1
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
    n = cfg.max_latency_frames + 1
    w = queue.head
    # Write first, then read latency_frames slots back: latency 0 reads the packet just sent.
    # Before latency_frames frames have passed, the slot read was never written (still False).
    packets = jax.tree.map(lambda b, x: b.at[w].set(x), queue.packets, packet_in)
    sent_ok = queue.sent_ok.at[w].set(ok_now)
    r = jnp.remainder(w - cfg.latency_frames, n)
    due = jax.tree.map(lambda b: b[r], packets)
    received = sent_ok[r]
    head = jnp.remainder(w + 1, n).astype(queue.head.dtype)
    out = jax.tree.map(lambda d, last: jnp.where(received, d, last), due, queue.last)
    return LinkQueue(packets, sent_ok, head, out), out, received
