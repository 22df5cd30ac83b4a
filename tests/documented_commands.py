"""The command lines the documentation shows (README.md's code blocks and command table, the configs' comments,
each tool's ``--help``), extracted as argument lists (:func:`documented_commands`).

A code block is read as a shell would: ``\\`` continuations joined, comments dropped, ``VAR=value`` assignments
and ``for v in a b; do ... done`` loops expanded, ``&&`` / ``;`` chains split. A command that elides part of
itself (``neural-ras-train ... ckpt_path=<run>/...``) is a fragment, not a command, and is left out; so is an
inline mention in prose unless it names a problem or an experiment and holds no placeholder."""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ("grid", "ras", "train", "verify")
_TOOL = re.compile(r"^neural-ras-(grid|ras|train|verify)$")


@dataclass(frozen=True)
class Command:
    """A documented command: where it is shown, the tool and its arguments."""

    where: str
    tool: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.where}: neural-ras-{self.tool} {' '.join(self.args)}"


def _strip_comment(line: str) -> str:
    """``line`` without a trailing ``# comment`` (outside quotes)."""
    out, quote = [], None
    for i, ch in enumerate(line):
        if ch in "'\"" and quote in (None, ch):
            quote = None if quote == ch else ch
        if ch == "#" and quote is None and (i == 0 or line[i - 1].isspace()):
            break
        out.append(ch)
    return "".join(out).rstrip()


def _expand(text: str, env: dict[str, str]) -> str:
    return re.sub(r"\$\{?([A-Za-z_][A-Za-z0-9_]*)\}?", lambda m: env.get(m.group(1), m.group(0)), text)


def _commands_of(statement: str, env: dict[str, str], where: str) -> list[Command]:
    """The neural-ras commands of one shell statement (``&&`` and ``;`` split, variables expanded)."""
    out = []
    for part in re.split(r"&&|;", statement):
        part = part.strip()
        assignment = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)=(\S+)", part)
        if assignment:
            env[assignment.group(1)] = _expand(assignment.group(2), env)
            continue
        words = shlex.split(_expand(part, env))
        while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", words[0]):  # VAR=value before a command
            words.pop(0)
        if words and _TOOL.match(words[0]) and "..." not in words:
            out.append(Command(where, _TOOL.match(words[0]).group(1), tuple(words[1:])))
    return out


def shell_commands(lines: list[str], where: str) -> list[Command]:
    """The commands of a shell code block's ``lines``."""
    joined: list[str] = []
    for line in lines:
        line = _strip_comment(line)
        if joined and joined[-1].endswith("\\"):
            joined[-1] = joined[-1][:-1].rstrip() + " " + line.strip()
        else:
            joined.append(line)
    env: dict[str, str] = {}
    out: list[Command] = []
    k = 0
    while k < len(joined):
        loop = re.fullmatch(r"\s*for (\w+) in ([^;]+); do\s*", joined[k])
        if loop:
            end = next(j for j in range(k, len(joined)) if joined[j].strip() == "done")
            for value in loop.group(2).split():
                for body in joined[k + 1:end]:
                    out += _commands_of(body, {**env, loop.group(1): value}, where)
            k = end + 1
            continue
        out += _commands_of(joined[k], env, where)
        k += 1
    return out


def readme_commands(path: Path = ROOT / "README.md") -> list[Command]:
    """README.md's commands: its shell code blocks, its command table's first column, and the inline commands
    of its prose that name a problem or an experiment and hold no placeholder."""
    lines = path.read_text().splitlines()
    out: list[Command] = []
    block: list[str] | None = None
    start = 0
    for number, line in enumerate(lines, start=1):
        fence = line.strip().startswith("```")
        if fence and block is None:
            block, start = ([] if line.strip() in ("```bash", "```sh", "```shell", "```console") else None), number
            if block is None:
                block = ["<skip>"]
            continue
        if fence:
            if block and block[0] != "<skip>":
                out += shell_commands(block, f"README.md:{start}")
            block = None
            continue
        if block is not None:
            block.append(line)
            continue
        for span in re.findall(r"`(neural-ras-[a-z]+ [^`]+)`", line):
            table = line.startswith("|") and line.index(span) < line.index("|", 1)
            complete = re.search(r"\b(problem|experiment)=", span) and not re.search(r"\.\.\.|<|\$", span)
            if table or complete:
                out += _commands_of(span, {}, f"README.md:{number}")
    return out


def config_commands(folder: Path = ROOT / "conf") -> list[Command]:
    """The commands in the configs' comments (``#   neural-ras-... # what it does``)."""
    out: list[Command] = []
    for path in sorted(folder.rglob("*.yaml")):
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            match = re.match(r"\s*#\s{2,}(neural-ras-\S+ .*)", line)
            if match:
                text = re.split(r"\s{2,}#", match.group(1))[0]
                out += _commands_of(text, {}, f"{path.relative_to(ROOT)}:{number}")
    return out


def help_commands(tool: str, text: str) -> list[Command]:
    """The commands a tool's ``--help`` text shows (its indented example lines)."""
    out: list[Command] = []
    for line in text.splitlines():
        if line.startswith("  neural-ras-"):
            out += _commands_of(_strip_comment(line), {}, f"neural-ras-{tool} --help")
    return out
