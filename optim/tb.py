"""TensorBoard scalars through the tensorboard package itself (no torch or TensorFlow needed)."""

from __future__ import annotations

import time
from pathlib import Path


class ScalarWriter:
    def __init__(self, logdir):
        # imported here: the tensorboard package takes a quarter of a second, which a refused command need not pay
        from tensorboard.compat.proto import event_pb2, summary_pb2
        from tensorboard.summary.writer.event_file_writer import EventFileWriter

        Path(logdir).mkdir(parents=True, exist_ok=True)
        self._writer = EventFileWriter(str(logdir))
        self._event, self._summary = event_pb2.Event, summary_pb2.Summary

    def add_scalar(self, tag: str, value: float, step: int):
        summary = self._summary(value=[self._summary.Value(tag=tag, simple_value=float(value))])
        self._writer.add_event(self._event(wall_time=time.time(), step=int(step), summary=summary))

    def close(self):
        self._writer.flush()
        self._writer.close()
