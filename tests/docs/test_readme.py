"""The README cannot rot: every `actseg ...` command in its code blocks parses, every subcommand it names answers
`--help`, and its Python snippets run as written (the live-rig snippet against a real daemon, with the daemon's
endpoints in place of the default ones; the CSV example in a scratch directory, with the one command between its
snippets that they need run from the README's own text)."""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from actseg.client.cli.main import build_parser
from tests.helpers import REPO

README = REPO / "README.md"
DEFAULT_INGEST, DEFAULT_PUBLISH = "tcp://127.0.0.1:5555", "tcp://127.0.0.1:5556"


def code_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced block."""
    return [(m.group(1), m.group(2)) for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.MULTILINE | re.DOTALL)]


def shell_commands(text: str) -> list[str]:
    """Lines of unlabelled or shell blocks that start with `actseg `, without their comments; a line ending in a
    backslash continues on the next."""
    out = []
    for lang, body in code_blocks(text):
        if lang not in ("", "sh", "bash", "shell", "console"):
            continue
        joined = re.sub(r"\\\n", " ", body)
        for line in joined.splitlines():
            line = line.strip()
            if line.startswith("actseg "):
                out.append(shlex.split(line, comments=True))
    return out


def python_snippets(text: str) -> list[str]:
    return [body for lang, body in code_blocks(text) if lang == "python"]


README_TEXT = README.read_text()
COMMANDS = shell_commands(README_TEXT)
SNIPPETS = python_snippets(README_TEXT)


def test_the_readme_shows_commands_and_snippets():
    names = {argv[1] for argv in COMMANDS}
    assert {"segment", "replay", "channels", "serve", "watch"} <= names, names
    assert len(SNIPPETS) >= 3                        # CSV writer, standing events, live rig
    assert any("RigPublisher" in s for s in SNIPPETS)


@pytest.mark.parametrize("argv", COMMANDS, ids=[" ".join(a[:2]) for a in COMMANDS])
def test_every_actseg_command_in_the_readme_parses(argv):
    parser = build_parser()
    try:
        args = parser.parse_args(argv[1:])
    except SystemExit as exc:                       # argparse's way of refusing
        pytest.fail(f"`{' '.join(argv)}` does not parse (exit {exc.code})")
    assert getattr(args, "func", None), f"`{' '.join(argv)}` names no command"


@pytest.mark.parametrize("command", sorted({argv[1] for argv in COMMANDS}))
def test_every_subcommand_in_the_readme_answers_help(command):
    proc = subprocess.run([sys.executable, "-m", "actseg.client.cli", command, "--help"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"actseg {command}" in proc.stdout


def test_the_commands_table_lists_every_command():
    table = README_TEXT.split("## Commands", 1)[1].split("\n## ", 1)[0]
    listed = set(re.findall(r"^\| `actseg (\w+)", table, re.MULTILINE))
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert listed == set(sub.choices), set(sub.choices) ^ listed


def _run(source: str, cwd: Path, name: str) -> None:
    code = compile(source, f"README.md: {name}", "exec")
    old = Path.cwd()
    os.chdir(cwd)
    try:
        exec(code, {"__name__": "__readme__"})
    finally:
        os.chdir(old)


@pytest.fixture()
def scratch(tmp_path):
    """A directory that looks like the repository root to the snippets (they read client/demo/data/...)."""
    (tmp_path / "client").symlink_to(REPO / "client", target_is_directory=True)
    return tmp_path


def test_the_csv_example_runs(scratch, capsys):
    writer = next(s for s in SNIPPETS if "np.savetxt" in s)
    _run(writer, scratch, "CSV writer")
    assert (scratch / "arms.csv").read_text().startswith("Time (ms),rhumerus.rx (deg)")
    # the command between the two snippets that writes what the second one reads, exactly as the README says it
    replay = next(a for a in COMMANDS if a[1] == "replay" and "--local" in a and "arms.jsonl" in a)
    proc = subprocess.run([sys.executable, "-m", "actseg.client.cli", *replay[1:]], cwd=scratch,
                          capture_output=True, text=True, timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stderr
    assert "taken as the time in milliseconds: 120 Hz" in proc.stderr
    assert "in degrees as the file says" in proc.stderr
    reader = next(s for s in SNIPPETS if "standing(" in s and "arms.jsonl" in s)
    capsys.readouterr()
    _run(reader, scratch, "standing events")
    out = capsys.readouterr().out
    count = int(out.split()[0])
    assert count >= 30 and "boundaries at" in out, out


def test_the_live_rig_snippet_runs_against_a_daemon(scratch, capsys):
    from actseg.client.daemon_process import DaemonProcess
    snippet = next(s for s in SNIPPETS if "RigPublisher" in s)
    assert DEFAULT_INGEST in snippet and DEFAULT_PUBLISH in snippet
    # the snippet sends as fast as the daemon takes it; a daemon that waits for the stream's fit however long it
    # takes prints what the README shows whatever the machine's load (the default waits at most 2 s, then the
    # switch comes later, or after a close not at all: docs/operations.md)
    with DaemonProcess({"calibration": {"max_hold_s": 600.0}}) as daemon:
        source = snippet.replace(DEFAULT_INGEST, daemon.ingest).replace(DEFAULT_PUBLISH, daemon.publish)
        _run(source, scratch, "live rig")
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "from  0.00 s: preset, order 3, fitted on 0 s", out[:3]
    assert out[1] == "from 13.00 s: calibrated, order 3, fitted on 10 s", out[:3]
    assert int(out[2].split()[0]) >= 30 and "boundaries at" in out[2]
    # what the README says the snippet prints
    assert f"`{out[0]}`" in README_TEXT and f"`{out[1]}`" in README_TEXT


def test_from_actseg_client_import_works():
    from actseg.client import RigPublisher, Subscriber, standing       # noqa: F401  (the README's imports)
    import actseg.client
    for name in actseg.client.__all__:
        assert getattr(actseg.client, name) is not None
