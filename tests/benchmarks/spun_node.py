"""The rclpy side the driver benchmarks share: rclpy initialised, one node on a
SingleThreadedExecutor spun by a thread, with a 1 Hz timer as the driver's diagnostics timer
(the executor's wake-ups that the measured loop competes with for the GIL)."""

from __future__ import annotations

import threading


class SpunNode:
    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        rclpy.init()
        self.node = rclpy.create_node(name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.node.create_timer(1.0, lambda: None)
        self._stop = threading.Event()
        self._spinner = threading.Thread(target=self._spin, daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def stop_spinning(self) -> None:
        """Before the drives close: nothing of ours runs in the executor any more."""
        self._stop.set()
        self._spinner.join(timeout=2.0)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown()
