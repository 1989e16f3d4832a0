"""The README's front door cannot drift from the code: every command in its commands table
exists and answers `--help`, every console script is in the table, and its links resolve."""

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

from srpo_lerobot.scripts.bench import BENCHMARKS

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
MAX_LINES = 160
HELP_TIMEOUT_S = 120
# a command's program and, for srpo-bench and make, its sub-command / target
COMMAND = re.compile(r"^\|\s*`(?P<program>[\w-]+)(?:\s+(?P<sub>\w[\w-]*))?")
LINK = re.compile(r"!?\[[^\]]*\]\((?P<target>[^)\s]+)\)")


def console_scripts() -> set[str]:
    return set(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"])


def make_targets() -> set[str]:
    return set(re.findall(r"^([\w-]+):", (REPO / "Makefile").read_text(), flags=re.M))


def commands_table() -> list[tuple[str, str | None]]:
    """(program, sub-command) per row of the README's `## Commands` table."""
    section = README.read_text().split("\n## Commands\n", 1)
    assert len(section) == 2, "README.md has no '## Commands' section"
    rows = []
    for line in section[1].split("\n## ", 1)[0].splitlines():
        match = COMMAND.match(line)
        if match:
            rows.append((match["program"], match["sub"]))
    assert rows, "README.md's commands table has no rows of the form | `command ...` | ... |"
    return rows


def help_command(program: str, sub: str | None) -> list[str]:
    """The argv that asks a table row's command for its help."""
    if program == "make":
        return ["make", "-n", sub]  # a dry run: the target exists and parses
    script = Path(sys.executable).parent / program
    assert script.is_file(), f"{script} is missing: run `make venv` to install the console scripts"
    return [str(script), sub, "--help"] if program == "srpo-bench" else [str(script), "--help"]


def test_readme_is_short():
    lines = len(README.read_text().splitlines())
    assert lines <= MAX_LINES, (
        f"README.md has {lines} lines; keep it to {MAX_LINES} (move detail to docs/)"
    )


def test_readme_links_resolve():
    broken = []
    for match in LINK.finditer(README.read_text()):
        target = match["target"].split("#", 1)[0]
        if not target or re.match(r"^[a-z]+:", target):  # anchors, https:, mailto:
            continue
        if not (README.parent / target).exists():
            broken.append(match["target"])
    assert not broken, f"README.md links to missing files: {broken}"


# a machine's own absolute path: a scratch folder or a home, which no reader's clone has
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:tmp|home|root|Users|work)/[\w.+-]+")


def test_results_and_docs_name_no_machine_paths():
    """Result files and docs speak of the project only: their commands reproduce from a clone."""
    files = [README, *(REPO / "docs").rglob("*.md"), *(REPO / "bench" / "results").glob("*")]
    found = {}
    for path in files:
        if path.is_file() and path.suffix in (".md", ".json"):
            hits = sorted(set(MACHINE_PATH.findall(path.read_text())))
            if hits:
                found[str(path.relative_to(REPO))] = hits
    assert not found, f"machine paths (use paths inside the repository, e.g. outputs/...): {found}"


def test_commands_table_names_real_commands():
    scripts, targets = console_scripts(), make_targets()
    rows = commands_table()
    for program, sub in rows:
        if program == "make":
            assert sub in targets, f"README names `make {sub}`, but the Makefile has no such target"
        elif program == "srpo-bench":
            assert sub in BENCHMARKS, (
                f"README names `srpo-bench {sub}`; known: {sorted(BENCHMARKS)}"
            )
        else:
            assert program in scripts, (
                f"README names `{program}`, not a console script in pyproject.toml"
            )
    named = {program for program, _ in rows}
    assert scripts <= named, (
        f"console scripts missing from README's commands table: {sorted(scripts - named)}"
    )
    benches = {sub for program, sub in rows if program == "srpo-bench"}
    assert set(BENCHMARKS) <= benches, (
        f"benchmarks missing from README's table: {sorted(set(BENCHMARKS) - benches)}"
    )


# Runs in one fresh interpreter: each console script file as __main__ with its argv, so LeRobot and
# torch are imported once for all of them (a process per script took minutes on 2 busy cores).
HELP_RUNNER = """
import contextlib, io, json, runpy, sys
results = []
for argv in json.loads(sys.argv[1]):
    sys.argv = list(argv)
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            runpy.run_path(argv[0], run_name="__main__")
        code = 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except Exception as error:
        code, out = 1, io.StringIO(f"{type(error).__name__}: {error}")
    results.append({"argv": argv, "code": code, "output": out.getvalue()})
print(json.dumps(results))
"""


def test_every_command_answers_help():
    argvs = sorted({tuple(help_command(program, sub)) for program, sub in commands_table()})
    make_runs = [argv for argv in argvs if argv[0] == "make"]
    script_runs = [list(argv) for argv in argvs if argv[0] != "make"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    env.setdefault("MUJOCO_GL", "egl")
    done = subprocess.run(
        [sys.executable, "-c", HELP_RUNNER, json.dumps(script_runs)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=HELP_TIMEOUT_S,
    )
    assert done.returncode == 0, f"the --help runner failed: {done.stderr[-2000:]}"
    results = json.loads(done.stdout.strip().splitlines()[-1])
    for argv in make_runs:
        run = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=60)
        results.append({"argv": argv, "code": run.returncode, "output": run.stdout + run.stderr})
    assert len(results) == len(argvs)
    failed = [
        f"{' '.join([Path(r['argv'][0]).name, *r['argv'][1:]])} -> exit {r['code']}: "
        f"{r['output'].strip()[-400:]}"
        for r in results
        if r["code"] != 0 or not r["output"].strip()
    ]
    assert not failed, "\n".join(failed)
