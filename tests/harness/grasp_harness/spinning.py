"""A node's callbacks run on a thread of their own, so that callers can wait for what arrives (and
time-stamp it as it arrives) while their own thread publishes or sleeps."""

from __future__ import annotations

import threading

from rclpy.executors import SingleThreadedExecutor


class BackgroundSpin:
    """Spins `node` on a daemon thread named `name` until close()."""

    def __init__(self, node, name: str):
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, name=name, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # the context was shut down under the spinning executor
            pass

    def close(self) -> None:
        """Stops the thread; call it before the node is destroyed (a thread left inside rclpy
        aborts the process at exit)."""
        self.executor.shutdown(timeout_sec=1.0)
        self._thread.join(timeout=5.0)
