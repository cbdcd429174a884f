"""Sinks: consume the servo loop's StepRecords and turn them into files and displays."""


class Sink:
    """Base class: every hook is optional."""

    def on_start(self, info) -> None:  # noqa: D401 - hooks
        pass

    def on_step(self, record) -> None:
        pass

    def on_end(self, result) -> None:
        pass
