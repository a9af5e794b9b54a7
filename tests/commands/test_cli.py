"""The ``sarl`` command line as a user meets it, each call a subprocess: help and refused typos
without the learner's imports, "did you mean" for commands, flags, choices and config names, one
interval notation, ``sarl eval``'s split and output folder, and ``--threads``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: A records folder (``sarl records``: final weights, no checkpoints) committed under results/.
RECORDS = ROOT / "results" / "anchor_drq_order" / "cartpole-swingup" / "drq" / "seed4"

#: Runs ``sarl.cli.main`` on argv, then prints its exit status and which heavy modules it imported.
PROBE = """
import json, sys
from sarl.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as e:
    rc = e.code
heavy = [m for m in ("torch", "matplotlib", "scipy", "sarl.train") if m in sys.modules]
print(json.dumps({"rc": rc, "heavy": heavy}))
"""


def _env() -> dict[str, str]:
    return dict(os.environ, OMP_NUM_THREADS="1")


def _probe(*argv: str) -> tuple[dict, str]:
    """``(exit status and heavy imports, stderr)`` of ``sarl ARGV`` in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=120, env=_env()
    )
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def _sarl(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sarl.cli", *argv], capture_output=True, text=True, timeout=timeout, env=_env()
    )


def _one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.mark.parametrize(
    "argv",
    [["--help"], ["train", "--help"], ["sweep", "--help"], ["report", "--help"], ["eval", "--help"]],
)
def test_help_imports_no_learner(argv: list[str]):
    got, _ = _probe(*argv)
    assert got == {"rc": 0, "heavy": []}


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["trian"], "sarl: error: argument COMMAND: invalid choice: 'trian'"),
        (["train", "--frams", "3000"], "unrecognized arguments: --frams 3000; did you mean --frames?"),
        (["sweep", "--methods", "m", "--tasks", "t", "--seeds", "1", "--engine", "rey"], "mean 'ray'?"),
        (["train", "--set", "env.compositing=pastee"], "'pastee' is not valid; did you mean 'paste'?"),
        (["train", "--set", "agnet.lr=1e-3"], "'agnet' is not a config section; did you mean 'agent'?"),
        (["train", "--set", "frames=0"], "frames=0 is out of range: valid values lie in [1, inf)"),
        (["eval", "results", "--split", "unsen"], "did you mean 'unseen'?"),
    ],
)  # fmt: skip
def test_a_typo_is_one_line_with_the_nearest_name_and_no_learner_import(argv: list[str], said: str):
    got, err = _probe(*argv)
    assert got == {"rc": 2, "heavy": []}
    assert said in _one_line(err)


def test_command_typo_names_the_command():
    _, err = _probe("trian")
    assert _one_line(err).endswith("did you mean 'train'? (see sarl --help)")


def test_one_nearness_rule_serves_config_and_cli():
    """``close_names``: at least 0.6 similar, within 0.1 of the nearest, at most 3, nearest first
    (ties: the alphabetically later first); the config's "did you mean" and the CLI's read it."""
    from sarl.config import close_names, did_you_mean

    # ratios against "lr": "lrs" 0.8, "lre" 0.8, "alr" 0.8, "l2" 0.5
    assert close_names("lr", ["l2", "lrs", "alr", "lre"]) == ["lrs", "lre", "alr"]
    assert close_names("lr", ["lrs", "alr", "lre", "xlrx"], n=2) == ["lrs", "lre"]
    # "batchsize": "batch_size" 0.947, "batches" 0.75 (more than 0.1 behind), "seed" below 0.6
    assert close_names("batchsize", ["seed", "batches", "batch_size"]) == ["batch_size"]
    assert close_names("zzz", ["lr", "seed"]) == [] and close_names("lr", []) == []
    assert did_you_mean("sarr", ["drq", "sar", "cresp"]) == "did you mean 'sar'? "
    assert did_you_mean("zzz", ["sar"]) == ""


def test_settings_and_errors_write_ranges_alike():
    """``sarl settings`` writes the range ``frames=0`` is refused with: ``[1, inf)``."""
    proc = _sarl("settings")
    assert proc.returncode == 0
    row = next(line for line in proc.stdout.splitlines() if line.startswith("| `frames` |"))
    assert "| [1, inf) |" in row
    assert "inf]" not in proc.stdout


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_eval_of_a_records_folder_without_out_is_refused_and_writes_nothing(tmp_path: Path):
    records = tmp_path / "results" / "drq" / "seed4"
    shutil.copytree(RECORDS, records)
    before = _tree(records)
    got, err = _probe("eval", str(records), "--episodes", "1")
    assert got == {"rc": 2, "heavy": []}
    line = _one_line(err)
    assert f"{records} is a records folder" in line and "--out DIR" in line
    assert _tree(records) == before


@pytest.mark.slow
@pytest.mark.rendering
def test_eval_of_a_records_folder_writes_under_out_and_backgrounds_warns(tmp_path: Path):
    records = tmp_path / "results" / "drq" / "seed4"
    shutil.copytree(RECORDS, records)
    before = _tree(records)
    out = tmp_path / "evals"
    proc = _sarl("eval", str(records), "--episodes", "1", "--backgrounds", "train", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    warning = [line for line in proc.stderr.splitlines() if "deprecated" in line]
    assert warning == [
        "sarl eval: warning: --backgrounds is deprecated: use --split train (--backgrounds is the "
        "background source in sarl train)"
    ]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["split"] == "train" and result["condition"] == "train"
    (written,) = out.glob("*.json")
    assert (
        written.name.startswith("train_")
        and json.loads(written.read_text())["mean_return"] == result["mean_return"]
    )
    assert _tree(records) == before
    # --split and a disagreeing --backgrounds: one line, nothing more written
    proc = _sarl("eval", str(records), "--split", "unseen", "--backgrounds", "train", "--out", str(out))
    assert proc.returncode == 2
    assert "--split unseen and --backgrounds train disagree" in proc.stderr.strip().splitlines()[-1]
    assert len(list(out.glob("*.json"))) == 1


def test_tsne_backgrounds_is_a_deprecated_alias_of_videos(tmp_path: Path):
    got, err = _probe(
        "tsne", str(RECORDS), "--backgrounds", "2", "--videos", "3", "--out", str(tmp_path / "t.png")
    )
    assert got["rc"] == 2
    lines = err.strip().splitlines()
    assert lines == [
        "sarl tsne: warning: --backgrounds is deprecated: use --videos 2 (--backgrounds is the background "
        "source in sarl train)",
        "sarl tsne: error: --videos 3 and --backgrounds 2 disagree: give --videos only",
    ]
    assert not list(tmp_path.iterdir())


#: Runs ``sarl.cli.main`` on argv, then prints its exit status and the thread counts the process
#: computes with: torch's, every OpenMP and BLAS pool's, and the variables a child would read.
THREADS_PROBE = """
import json, os, sys
from sarl.cli import main
rc = main(sys.argv[1:])
import torch
from threadpoolctl import threadpool_info
pools = sorted({(p["user_api"], p["num_threads"]) for p in threadpool_info()})
print(json.dumps({"rc": rc, "torch": torch.get_num_threads(), "pools": pools,
                  "env": os.environ.get("OMP_NUM_THREADS")}))
"""


def _threads_probe(*argv: str) -> dict:
    """What :data:`THREADS_PROBE` prints for ``sarl ARGV``, run without OMP_NUM_THREADS, so that
    each library starts at every core."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    proc = subprocess.run(
        [sys.executable, "-c", THREADS_PROBE, *argv], capture_output=True, text=True, timeout=300, env=env
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.rendering
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: every count is 1 without --threads")
def test_threads_sets_every_pool_of_eval_and_tsne(tmp_path: Path):
    out = tmp_path / "evals"
    got = _threads_probe("eval", str(RECORDS), "--episodes", "1", "--out", str(out), "--threads", "1")
    assert got["rc"] == 0 and got["torch"] == 1 and got["env"] == "1"
    assert got["pools"] and {n for _, n in got["pools"]} == {1}, got["pools"]
    # without it, this environment starts torch at every core (so the assertions above can fail)
    unlimited = _threads_probe("settings")
    assert unlimited["torch"] > 1 and max(n for _, n in unlimited["pools"]) > 1, unlimited
    # (the records' run trained on clean frames: measured over the built-in videos)
    got = _threads_probe(
        "tsne", str(RECORDS), "--episodes", "1", "--videos", "2", "--max-states", "12", "--perplexity",
        "5", "--set", "env.backgrounds=builtin", "--no-run-files", "--no-progress", "--out",
        str(tmp_path / "t.png"), "--threads", "1",
    )  # fmt: skip
    assert got["rc"] == 0 and got["torch"] == 1 and {n for _, n in got["pools"]} == {1}, got
    assert (tmp_path / "t.json").exists()


@pytest.mark.parametrize("command", ["eval", "tsne"])
def test_threads_below_one_is_one_line_and_writes_nothing(command: str, tmp_path: Path):
    argv = [command, str(RECORDS), "--out", str(tmp_path / "o.png"), "--threads", "0"]
    if command == "tsne":
        argv.append("--no-run-files")
    got, err = _probe(*argv)
    assert got["rc"] == 2
    assert _one_line(err) == f"sarl {command}: error: --threads 0: give a number of threads of at least 1"
    assert not list(tmp_path.iterdir())
