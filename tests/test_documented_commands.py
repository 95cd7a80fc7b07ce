"""Every `dsbench` command in the README and the plugin READMEs works as written.

Each command line of their code blocks is parsed by the real parser (options and values as
written, comma lists with negative numbers included); the ones that take seconds are also run,
as written, in a scratch folder. The long ones (the main job, full sweeps, the figures, a real
arm) are run by `.ci/run` (`make test` here) or need hardware, and are parsed only.
"""

import re
import shlex
from pathlib import Path

import pytest

from dsbench.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
READMES = [ROOT / "README.md", *sorted((ROOT / "plugins").glob("*/README.md"))]
#: run as written (in this order, in one scratch folder: later ones use what earlier ones wrote)
RUN = [
    "dsbench plugins",
    "dsbench learners --params",
    "dsbench validate my_demos/",
    "dsbench run -l linear -d my_demos/",
    "dsbench bench -l linear -d lasa/GShape --json",
    "dsbench fit -l linear -d ur5e/grasp-pose -o grasp.npz",
    "dsbench sim -m grasp.npz --task ur5e/grasp --start 0 --perturb-at 1.0 --record run.csv",
]
#: exit statuses that mean "ran as documented": `sim` exits 1 when some of its runs failed the task
OK_STATUS = {"dsbench sim -m grasp.npz --task ur5e/grasp --start 0 --perturb-at 1.0 --record run.csv": (0, 1)}


def documented_commands() -> list[tuple[str, str]]:
    """(readme, command) for each `dsbench ...` line of a code block, continuations joined,
    comments dropped; synopsis lines (placeholders such as IP, MODEL, [...], (...)) left out."""
    out = []
    for readme in READMES:
        block, pending = False, ""
        for line in readme.read_text().splitlines():
            if line.startswith("```"):
                block, pending = not block, ""
                continue
            if not block:
                continue
            text = pending + line.split(" #")[0].strip() if pending else line.split(" #")[0].strip()
            if text.endswith("\\"):
                pending = text[:-1] + " "
                continue
            pending = ""
            if not text.startswith("dsbench ") or re.search(r"[\[\]()]|\.\.\.|\bIP\b|\bMODEL\b|\bFILE\b", text):
                continue
            out.append((readme.relative_to(ROOT).as_posix(), text))
    return out


COMMANDS = documented_commands()


def test_the_readmes_document_the_commands_we_run():
    written = {cmd for _, cmd in COMMANDS}
    assert len(COMMANDS) >= 15
    missing = [cmd for cmd in RUN if cmd not in written]
    assert not missing, f"commands run here are no longer in a README: {missing}"


@pytest.mark.parametrize("readme,command", COMMANDS, ids=[c for _, c in COMMANDS])
def test_each_documented_command_parses_as_written(readme, command):
    parser = build_parser()
    try:
        args = parser.parse_args(shlex.split(command)[1:])
    except SystemExit as exc:  # a usage error: the README shows a command that does not exist
        pytest.fail(f"{readme}: `{command}` is refused by the parser (exit {exc.code})")
    assert getattr(args, "func", None) is not None, f"{readme}: `{command}` names no command"


def test_the_quick_documented_commands_run_as_written(cli, tmp_path):
    from dsbench.testing import write_toy_dataset

    write_toy_dataset(tmp_path / "my_demos")
    for command in RUN:
        res = cli(*shlex.split(command)[1:], cwd=tmp_path)
        assert res.returncode in OK_STATUS.get(command, (0,)), f"`{command}` failed ({res.returncode}): {res.stderr[-2000:]}"
        assert "Traceback" not in res.stderr, command
    assert (tmp_path / "grasp.npz").is_file() and (tmp_path / "results" / "rows").is_dir()
    assert (tmp_path / "run.csv").is_file()  # one start: the recording under the name asked for


def test_the_scripts_the_plugin_readmes_name_exist_and_compile():
    """`python plugins/<name>/<script>.py` lines (benchmarks of minutes, run by hand): the file is
    there and is valid Python; `pip install -e` and `pytest` lines name folders that exist."""
    import py_compile

    seen = 0
    for readme in READMES:
        for line in readme.read_text().splitlines():
            for path in re.findall(r"(?:python|pytest|pip install -e)\s+(?:-m pytest\s+)?(plugins/[\w./-]+)", line):
                target = ROOT / path
                assert target.exists(), f"{readme.name}: {path} does not exist"
                if target.suffix == ".py":
                    py_compile.compile(str(target), doraise=True)
                seen += 1
    assert seen >= 4
