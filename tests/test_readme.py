"""Every command in the README runs as written (with short durations), from a fresh folder."""

from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import pytest

from payloadstl.cli import main

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    """The ``payloadstl ...`` lines of the README's sh blocks, continuations joined, comments cut."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    out = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.split("  #")[0].split(" # ")[0].strip()
            if line.startswith("payloadstl "):
                out.append(line)
    return out


def _short(argv: list[str]) -> list[str] | None:
    """The command made quick: 2 s missions, 2 runs, a budget of 4; None to leave out (and why)."""
    cmd = argv[1] if len(argv) > 1 else ""
    if cmd in ("bench", "sim", "node") or "--video" in argv or "--scheduler" in argv:
        # benchmarks fly for minutes; video needs GL; a scheduler needs a cluster; sim and node
        # are the two halves of one flight in two terminals (tests/sil flies them as a pair)
        return None
    if cmd in ("run", "campaign", "falsify", "sil"):
        argv = [*argv, "--set", "duration=2"]
    quick = {"--runs": "2", "--budget": "4"}
    argv = [quick[argv[i - 1]] if i and argv[i - 1] in quick else a for i, a in enumerate(argv)]
    if cmd == "campaign" and "--runs" not in argv:
        argv += ["--runs", "2"]
    return argv[1:]


def test_the_readme_has_commands():
    cmds = readme_commands()
    assert len(cmds) > 10 and any(c.startswith("payloadstl run ") for c in cmds)


@pytest.mark.slow
def test_every_readme_command_runs_as_written(tmp_path, capsys, monkeypatch):
    (tmp_path / "src").symlink_to(ROOT / "src")  # the README's relative paths (examples)
    monkeypatch.chdir(tmp_path)
    ran = 0
    import io

    for line in readme_commands():
        words = shlex.split(line)
        stdin = None
        if "<" in words:  # `< FILE`: the file on standard input
            k = words.index("<")
            words, stdin = words[:k] + words[k + 2 :], words[k + 1]
        argv = _short(words)
        if argv is None:
            continue
        if stdin is not None:
            monkeypatch.setattr("sys.stdin", io.StringIO(Path(stdin).read_text()))
        code = main(argv)
        err = capsys.readouterr().err
        assert code in (0, 3), f"{line}: exit {code}: {err[-400:]}"
        assert "Traceback" not in err and "error:" not in err, f"{line}: {err[-400:]}"
        ran += 1
    assert ran >= 12
    assert os.path.isdir(tmp_path / "runs" / "d1")
