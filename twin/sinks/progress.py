"""A one-line progress display on a terminal; silent when stdout is not a TTY (CI logs)."""

from __future__ import annotations

import sys
import time

from twin.sinks import Sink


class ProgressSink(Sink):
    def __init__(self, label: str, max_iterations: int, stream=None, force: bool | None = None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if force is None else force
        self.label = label
        self.max = max_iterations
        self.t0 = time.perf_counter()

    def on_step(self, r):
        if not self.enabled or (r.iteration % 5):
            return
        el = time.perf_counter() - self.t0
        rate = (r.iteration + 1) / el if el > 0 else 0.0
        self.stream.write(
            f"\r{self.label}: it {r.iteration:4d}/{self.max}  |e|^2 {r.cost:10.4g}  "
            f"err {r.error.t_norm_mm:7.1f} mm {r.error.r_norm_deg:5.2f} deg  {rate:5.1f} it/s "
        )
        self.stream.flush()

    def on_end(self, result):
        if self.enabled:
            self.stream.write(f"\r{self.label}: {result.outcome} after {result.iterations} it" + " " * 40 + "\n")
            self.stream.flush()
