"""What a user's terminal shows of a captured stream: progress bars redraw their line with carriage returns, and
an erased bar leaves an empty line, so the lines a person reads are the last carriage-return segment of each."""

from __future__ import annotations


def terminal_lines(text: str) -> list[str]:
    """Return the non-empty lines a terminal shows for ``text`` (each line's text after its last ``\\r``)."""
    out = []
    for line in text.split("\n"):
        shown = line.rsplit("\r", 1)[-1].strip()
        if shown:
            out.append(shown)
    return out
