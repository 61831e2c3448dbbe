"""Live Foxglove view of the graph (pure helpers of the ``foxglove_bridge`` node; no rclpy).

- :mod:`.convert`: arrays -> Foxglove SDK messages (images, poses, transforms, point clouds, scene lines);
- :mod:`.bridge`: :class:`FoxgloveBridge`, the SDK WebSocket server with per-topic channels and latching;
- :mod:`.access`: loopback by default, a token relay when the graph's remote switch is on.
"""

from rock_tracking.foxglove.access import Binding, TokenRelay, load_token, plan_binding
from rock_tracking.foxglove.bridge import SUBPROTOCOL, FoxgloveBridge

__all__ = ["SUBPROTOCOL", "Binding", "FoxgloveBridge", "TokenRelay", "load_token", "plan_binding"]
