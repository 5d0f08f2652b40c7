"""Options declared once and shared by many commands, gathered into one parameter.

`gathered(into, options, build)` makes a decorator: the command declares one parameter named
`into`; the decorator puts `options` in its signature instead (after its own, so typer lists
them there) and calls it with `into=build(**the options' values)`. Decorators stack, each
gathering its own options. `connection.connection_options` and `common.scenario_options` are
made with it.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

Command = TypeVar("Command", bound=Callable[..., Any])


def option(name: str, annotation: Any, default: Any) -> inspect.Parameter:
    """One shared option: a keyword parameter with its typer `Annotated` type and default."""
    return inspect.Parameter(
        name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation
    )


def gathered(
    into: str, options: Sequence[inspect.Parameter], build: Callable[..., Any]
) -> Callable[[Command], Command]:
    """Replace a command's parameter `into` by `options`, and hand it `build(**options)`."""
    names = [p.name for p in options]

    def decorate(command: Command) -> Command:
        own = list(inspect.signature(command, eval_str=True).parameters.values())
        if [p.name for p in own].count(into) != 1:
            raise TypeError(f"{command.__name__} takes no `{into}` parameter")
        own = [p for p in own if p.name != into]

        @functools.wraps(command)
        def with_options(**given: Any) -> Any:
            values = {name: given.pop(name) for name in names}
            return command(**given, **{into: build(**values)})

        # typer reads the command's parameters from its signature and annotations
        params = [*own, *options]
        with_options.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        with_options.__annotations__ = {p.name: p.annotation for p in params}
        del with_options.__wrapped__
        return with_options  # type: ignore[return-value]

    return decorate
