"""Commands the docs show as runnable, run as a user runs them: a subprocess, its exit status and
its output."""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_own_agent_example_runs_as_documented():
    """``python examples/own_agent.py`` (docs/own_agent.md): three updates, each line its index and
    the metrics as plain numbers."""
    proc = _run("examples/own_agent.py")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert [ln.split(" ", 1)[0] for ln in lines] == ["0", "1", "2"]
    for ln in lines:
        metrics = ast.literal_eval(ln.split(" ", 1)[1])
        assert {"rl_loss", "aux/sar/mse", "aux/sar/cs"} <= set(metrics)
        assert all(isinstance(v, float) for v in metrics.values())


def test_skybox_size_benchmark_prints_one_json_line_per_task():
    import json

    proc = _run(
        "benchmarks/skybox_size.py", "--tasks", "cartpole-swingup", "--sizes", "64", "32",
        "--image-size", "16", "--repeats", "1",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    (line,) = proc.stdout.strip().splitlines()
    row = json.loads(line)
    assert row["task"] == "cartpole-swingup" and row["reference_size"] == 64
    assert set(row["sizes"]) == {"64", "32"} and row["sizes"]["64"]["max_diff"] == 0
    assert row["sizes"]["32"]["upload_ms"] > 0


def test_a_setting_the_run_does_not_use_is_refused_before_anything_is_written(tmp_path: Path):
    run = tmp_path / "run"
    cases = [
        (["--video-dir", "/nonexistent/videos"], "used only by env.backgrounds='davis'"),
        (
            ["--task", "driving", "--set", "env.compositing=paste"],
            "Control setting, which the task 'driving' does not use",
        ),
        (["--set", "env.compositing=paste", "--set", "env.skybox_size=100"], "used only by env.compositing"),
        (["--set", "agent.batchsize=64"], "unknown field 'batchsize'; did you mean 'batch_size'?"),
        (["--task", "cartpole-swingupp"], "did you mean 'cartpole-swingup'"),
        (["--method", "sarr"], "unknown method 'sarr'; did you mean 'sar'?"),
        (["--set", "seed_steps=4"], "seed_steps=4 is too few for sar, which samples windows of T=5"),
        (["--set", "method_options.num_thetaa=3"], "did you mean 'num_theta'"),
    ]
    for args, message in cases:
        proc = _run("-m", "sarl.cli", "train", *args, "--run-dir", str(run), timeout=120)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr[-1500:]
        assert "Traceback" not in proc.stderr and not run.exists()


def test_a_grid_sweep_dry_run_as_docs_analysis_shows_it(tmp_path: Path):
    """docs/analysis.md's ``sarl sweep ... --grid agent.lr=1e-3,5e-4 --dry-run``: six runs planned,
    in a folder per value; nothing written."""
    runs = tmp_path / "runs"
    proc = _run(
        "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cartpole-swingup", "--seeds", "1-3",
        "--grid", "agent.lr=1e-3,5e-4", "--dry-run", "--runs-dir", str(runs), timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = proc.stdout.strip().splitlines()
    assert rows[-1] == "6 runs: 6 planned"
    assert (
        sum("drq agent.lr=1e-3" in r for r in rows) == 3 and sum("drq agent.lr=5e-4" in r for r in rows) == 3
    )
    assert not runs.exists()
    bad = _run(
        "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cartpole-swingup", "--seeds", "1",
        "--grid", "agent.lr=1e-3,0", "--runs-dir", str(runs), timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "agent.lr=0" in bad.stderr and "out of range" in bad.stderr
    assert not runs.exists()


def test_docs_config_md_is_what_sarl_settings_prints():
    """docs/config.md is generated from the declarations (``sarl settings > docs/config.md``):
    stale when a setting, range, default or doc changes without it."""
    proc = _run("-m", "sarl.cli", "settings", timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout == (ROOT / "docs" / "config.md").read_text(), (
        "docs/config.md is stale: run `sarl settings > docs/config.md`"
    )
    rows = {ln.split(" | ")[0].strip("| `") for ln in proc.stdout.splitlines() if ln.startswith("| `")}
    assert {"env.image_size", "agent.lr", "frames", "num_theta", "cf_update"} <= rows


def test_every_range_and_resumable_field_comes_from_its_declaration():
    import dataclasses

    from sarl.config import RANGES, RESUMABLE_FIELDS, AgentConfig, DMCEnvConfig, DrivingEnvConfig, TrainConfig

    declared = {
        prefix + f.name: f.metadata
        for cls, prefix in (
            (DMCEnvConfig, "env."),
            (DrivingEnvConfig, "env."),
            (AgentConfig, "agent."),
            (TrainConfig, ""),
        )
        for f in dataclasses.fields(cls)
    }
    assert RANGES == {k: m["range"] for k, m in declared.items() if "range" in m}
    assert set(RESUMABLE_FIELDS) == {k for k, m in declared.items() if m.get("resumable")}
    assert RANGES["env.image_size"] == (8, None, False, False) and RANGES["agent.lr"] == (
        0.0,
        None,
        True,
        False,
    )
    assert {"frames", "label", "env.video_dir"} <= set(RESUMABLE_FIELDS) and "seed" not in RESUMABLE_FIELDS


# ------------------------------------------------------------------ every code block of the docs
# The conventions, as README.md "Documentation" states them: a ```python or ```bash block runs as
# written, from the repository root with the virtual environment active; a Python block whose
# first line is CONTINUES runs after the blocks before it on its page; a `print` line's comment
# starts with what it prints (`...` any text, a colon after it the start of an explanation); a
# shell block the tests cannot run starts with NOT_RUN and the reason; a block without a language
# is a synopsis or a diagram, and a command in it names a placeholder.
DOCS = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "docs" / "methods").glob("*.md")),
    ROOT / "experiments" / "README.md",
]
FENCE = re.compile(r"^([ \t]*)```(\S*)\n(.*?)^\1```[ \t]*$", re.M | re.S)
NOT_RUN = "# not run by the tests: "
CONTINUES = "# continues the block above"
#: the framework extras a block may need, by the module it imports
EXTRAS = {"sb3": "stable_baselines3", "torchrl": "torchrl", "stable_baselines3": "stable_baselines3"}


@dataclasses.dataclass(frozen=True)
class Block:
    doc: Path
    line: int
    lang: str
    code: str

    @property
    def name(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}"


def _blocks() -> list[Block]:
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for m in FENCE.finditer(text):
            code = textwrap.dedent(m.group(3))  # a block inside a list item is indented
            out.append(Block(doc, text.count("\n", 0, m.start()) + 1, m.group(2), code))
    return out


BLOCKS = _blocks()


def _python_chain(block: Block) -> str:
    """The code that runs for ``block``: the block, after the blocks it continues."""
    page = [b for b in BLOCKS if b.doc == block.doc and b.lang == "python" and b.line <= block.line]
    start = len(page) - 1
    while page[start].code.startswith(CONTINUES):
        assert start > 0, f"{block.name} continues no block"
        start -= 1
    return "\n".join(b.code for b in page[start:])


def _missing_extra(code: str) -> str | None:
    """The framework a block (or a script its command runs) imports and this environment lacks."""
    scripts = re.findall(r"\bpython\S* +(\S+\.py)", code)
    text = code + "".join((ROOT / s).read_text() for s in scripts if (ROOT / s).is_file())
    for mod in re.findall(r"^\s*(?:from|import) +(?:sarl\.integrations\.)?(\w+)", text, flags=re.M):
        if mod in EXTRAS and importlib.util.find_spec(EXTRAS[mod]) is None:
            return EXTRAS[mod]
    return None


def _shown_output(line: str) -> re.Pattern | None:
    """What a ``print(...)  # comment`` line says it prints, as a pattern of its printed line."""
    if not re.match(r"\s*print\(", line):
        return None
    assert "  # " in line, f"a print without the comment that shows its output: {line.strip()}"
    comment = line.split("  # ", 1)[1].strip()
    cuts = [m.start() for m in re.finditer(":", comment)] + [len(comment)]
    alternatives = [".*".join(map(re.escape, comment[:c].split("..."))) for c in cuts]
    return re.compile("|".join(f"(?:{a})" for a in alternatives))


def _sandbox(tmp: Path) -> dict[str, str]:
    """A copy of the repository root, made of links (``results/`` a folder of links, so that a
    command writing under it writes here), with an activated environment's ``python`` and
    ``sarl`` (``.venv/bin`` first on the PATH): the environment a block runs in."""
    for entry in ROOT.iterdir():
        if entry.name not in {".git", ".venv", "results", "runs"}:
            (tmp / entry.name).symlink_to(entry)
    (tmp / "results").mkdir()
    for entry in (ROOT / "results").iterdir():
        (tmp / "results" / entry.name).symlink_to(entry)
    bin_dir = tmp / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for name, body in (
        ("python", f'exec {sys.executable} "$@"'),
        ("sarl", f'exec {sys.executable} -m sarl.cli "$@"'),
    ):
        (bin_dir / name).write_text(f"#!/bin/sh\n{body}\n")
        (bin_dir / name).chmod(0o755)
    # set up already: scripts/setup.sh, should a block run it, installs nothing through these
    (bin_dir.parent / ".sarl-installed").touch()
    src = str(ROOT / "src")
    return dict(
        os.environ,
        PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
        PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])),
        OMP_NUM_THREADS="1",
        RL_WARNINGS="0",
    )


def test_every_code_block_follows_the_conventions():
    """Each block is Python, shell or a synopsis; a shell block that is not run says why; a command
    in a synopsis names a placeholder (else it belongs in a ```bash block, run or marked)."""
    assert {b.lang for b in BLOCKS} <= {"", "python", "bash"}, {b.name: b.lang for b in BLOCKS}
    assert sum(b.lang == "python" for b in BLOCKS) >= 10 and sum(b.lang == "bash" for b in BLOCKS) >= 10
    placeholder = re.compile(r"\[|\.\.\.|\b[A-Z][A-Z_]{2,}\b|<\w")
    for b in BLOCKS:
        if b.lang == "bash" and b.code.startswith("# not run"):
            assert b.code.startswith(NOT_RUN) and len(b.code.splitlines()[0]) > len(NOT_RUN) + 5, b.name
        if b.lang == "":
            for line in re.sub(r"\\\n", " ", b.code).splitlines():  # a command with its continuations
                if re.match(r"(sarl|python|bash|\.venv/bin/)\S* ", line):
                    assert placeholder.search(line), (
                        f"{b.name}: a runnable command outside a bash block: {line}"
                    )
    assert _shown_output("print(x)  # 10 ['a', ...]: the keys").fullmatch("10 ['a', 'b']")
    assert not _shown_output("print(x)  # 10 ['a', ...]: the keys").fullmatch("1")
    assert _shown_output("print(x)  # {'a': 1}").fullmatch("{'a': 1}")


@pytest.mark.rendering
@pytest.mark.parametrize("block", [b for b in BLOCKS if b.lang == "python"], ids=lambda b: b.name)
def test_python_block_runs_as_written(block: Block, tmp_path: Path):
    """The block (after the blocks it continues) as a script in a fresh interpreter: exit 0, and
    each printed line the one its ``print``'s comment shows."""
    code = _python_chain(block)
    if extra := _missing_extra(code):
        pytest.skip(f"{extra} (a framework extra) is not installed")
    shown = [p for p in map(_shown_output, code.splitlines()) if p is not None]
    env = _sandbox(tmp_path)
    (tmp_path / "snippet.py").write_text(code)
    proc = subprocess.run(
        [sys.executable, "snippet.py"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    printed = proc.stdout.strip("\n").splitlines() if proc.stdout.strip() else []
    assert len(printed) == len(shown), proc.stdout
    for line, pattern in zip(printed, shown, strict=True):
        assert pattern.fullmatch(line), f"printed {line!r}, the comment shows {pattern.pattern!r}"


@pytest.mark.rendering
@pytest.mark.parametrize(
    "block", [b for b in BLOCKS if b.lang == "bash" and not b.code.startswith(NOT_RUN)], ids=lambda b: b.name
)
def test_shell_block_runs_as_written(block: Block, tmp_path: Path):
    """The block by ``bash -e`` from the repository root with the environment active: exit 0,
    no traceback."""
    if extra := _missing_extra(block.code):
        pytest.skip(f"{extra} (a framework extra) is not installed")
    env = _sandbox(tmp_path)
    proc = subprocess.run(
        ["bash", "-e", "-o", "pipefail", "-c", block.code],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and proc.stdout.strip(), proc.stderr[-3000:]
