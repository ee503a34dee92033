"""nbdev's cell directives (`#| export`, `#| hide`, `#| slow`, `#| eval: false`), read the same way by the docs build
(`docs.py`) and the outputs tool (`outputs.py`)."""
import re

DIRECTIVE = re.compile(r"^\s*#\s*\|\s*(.*)$")


def directives(src: str) -> dict:
    "The nbdev directives of a cell (`#| export`, `#| hide`, `#| default_exp x`), name -> argument string."
    out = {}
    for line in src.splitlines():
        m = DIRECTIVE.match(line)
        if m is None:
            if line.strip(): break
            continue
        name, _, arg = m.group(1).strip().partition(" ")
        out[name] = arg.strip()
    return out


def strip_directives(src: str) -> str:
    "The cell source without its leading `#|` lines."
    lines = src.splitlines()
    while lines and (DIRECTIVE.match(lines[0]) or not lines[0].strip()):
        lines.pop(0)
    return "\n".join(lines)
