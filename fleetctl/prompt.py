"""Questions to the operator at the terminal, asked without blocking the event loop.

``ask(console, question, choices)`` prints the question and waits for a line on stdin through
the event loop's reader (never a thread blocked in ``input()``, which would keep the process
alive after a cancellation): telemetry keeps flowing and the vehicles keep flying while the
operator thinks. The answer is the first letter of a choice (or its whole name); anything else
repeats the question. Cancelling the waiting task (a second Ctrl-C) removes the reader.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys

from rich.console import Console

__all__ = ["ask", "is_interactive"]


def is_interactive() -> bool:
    """True when stdin and stdout are a terminal: an operator is there to answer."""
    try:
        return sys.stdin.isatty() and sys.stdout.isatty()
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


def _match(answer: str, choices: dict[str, str]) -> str | None:
    text = answer.strip().lower()
    if not text:
        return None
    for key in choices:
        if text == key or text == key[0]:
            return key
    return None


async def ask(console: Console, question: str, choices: dict[str, str]) -> str:
    """Ask until the operator picks one of ``choices`` (key -> description); the key.

    Keys must start with distinct letters: "k" or "keep" both answer ``keep``."""
    loop = asyncio.get_running_loop()
    fd = sys.stdin.fileno()
    lines: asyncio.Queue[str] = asyncio.Queue()
    pending = ""

    def readable() -> None:
        nonlocal pending
        try:
            data = os.read(fd, 1024)
        except (BlockingIOError, InterruptedError):
            return
        if not data:  # end of input: nobody can answer any more
            lines.put_nowait("\x04")
            return
        pending += data.decode(errors="replace")
        while "\n" in pending:
            line, pending = pending.split("\n", 1)
            lines.put_nowait(line)

    menu = ", ".join(f"[bold]{k[0]}[/bold]{k[1:]} ({v})" for k, v in choices.items())
    loop.add_reader(fd, readable)
    try:
        while True:
            console.print(f"{question} {menu}? ", end="")
            line = await lines.get()
            if line == "\x04":
                raise EOFError("stdin closed while asking the operator")
            picked = _match(line, choices)
            if picked is not None:
                return picked
            console.print(f"'{line.strip()}' is not one of the choices")
    finally:
        with contextlib.suppress(ValueError, OSError):
            loop.remove_reader(fd)
