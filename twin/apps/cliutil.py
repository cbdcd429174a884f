"""What every command of the CLI shares: the one-line refusal and the flag types."""

from __future__ import annotations

import math
import sys

import click


class Finite(click.ParamType):
    """A finite float, optionally in [lo, hi] (click's FloatRange lets NaN through)."""

    name = "number"

    def __init__(self, lo: float | None = None, hi: float | None = None, lo_open: bool = False):
        self.lo, self.hi, self.lo_open = lo, hi, lo_open

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"expected a number, got {value!r:.40}", param, ctx)
        if not math.isfinite(x):
            self.fail(f"expected a finite number, got {value!r:.40}", param, ctx)
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            self.fail(f"expected a number {'>' if self.lo_open else '>='} {self.lo:g}, got {x:g}", param, ctx)
        if self.hi is not None and x > self.hi:
            self.fail(f"expected a number <= {self.hi:g}, got {x:g}", param, ctx)
        return x


def fail(msg: str):
    """Bad input: one line on stderr, exit code 2, no traceback."""
    click.echo(f"twin: error: {' '.join(str(msg).split())}", err=True)
    sys.exit(2)


class Terminated(KeyboardInterrupt):
    """SIGTERM outside a run (a run routes it to its stop flag): unwinds like Ctrl-C, exit 143."""


def raise_terminated(signum, frame):
    raise Terminated()


def interrupt_code(exc: BaseException) -> int:
    """The exit code of an interrupt: 143 for SIGTERM (:class:`Terminated`, also as the cause of
    click's Abort), 130 for SIGINT."""
    while exc is not None:
        if isinstance(exc, Terminated):
            return 143
        exc = exc.__cause__ or exc.__context__
    return 130


def input_errors() -> tuple:
    """The exceptions that mean bad input (one line, exit 2)."""
    from twin.validate import InputError

    return (InputError, FileNotFoundError)


class MethodName(click.ParamType):
    """A name of the method registry (built-ins and plug-ins, looked up when the flag is read);
    ``extra`` names accepted besides (e.g. 'all')."""

    name = "method"

    def __init__(self, extra=()):
        self.extra = tuple(extra)

    def convert(self, value, param, ctx):
        from twin import methods

        known = methods.names()
        if value in known or value in self.extra:
            return value
        broken = methods.plugin_errors().get(value)
        self.fail(broken or f"expected one of {', '.join((*known, *self.extra))}, got {value!r:.40}", param, ctx)

    def get_metavar(self, param, ctx=None):
        from twin import methods

        return "[" + "|".join((*methods.names(), *self.extra)) + "]"



class Values(click.Option):
    """An option taking one or more values up to the next long flag (``--edges 0 0.25 0.5``); its
    value is them joined by spaces, split and converted by the command."""

    def add_to_parser(self, parser, ctx):
        made = super().add_to_parser(parser, ctx)
        for name in self.opts:
            opt = parser._long_opt.get(name) or parser._short_opt.get(name)
            if opt is None:
                continue
            process = opt.process

            def greedy(value, state, process=process):
                values = [value]
                while state.rargs and not state.rargs[0].startswith("--"):  # negative numbers are values
                    values.append(state.rargs.pop(0))
                process(" ".join(values), state)

            opt.process = greedy
        return made
