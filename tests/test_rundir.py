"""The run directory module: config diff, resume conflicts, status, records export."""

from __future__ import annotations

import dataclasses
import json

import pytest

from sarl.cli import main as cli_main
from sarl.config import TrainConfig, apply_overrides, to_dict, train_config_from_dict
from sarl.rundir import RunDir, config_diff, export_records, resume_conflicts


def test_config_diff_names_nested_fields_and_method_options():
    a = {"seed": 1, "agent": {"lr": 0.0005, "batch_size": 256}, "method_options": {"num_theta": 128}}
    b = {"seed": 1, "agent": {"lr": 0.001, "batch_size": 256}, "method_options": {"num_theta": 256, "x": 1}}
    assert config_diff(a, b) == [
        "agent.lr: 0.0005 -> 0.001",
        "method_options.num_theta: 128 -> 256",
        "method_options.x: <unset> -> 1",
    ]


def test_a_config_file_written_as_asked_reads_back_as_it_ran(tmp_path):
    """A config.json without ``config_format`` (written before files held what ran) of a SAR
    reference run with ``method_options.updates_per_step=2``: its ``agent.updates_per_step=1``
    was the default, which let SAR run 2; it resolves to 2 and to the task's action repeat, and a
    resume in the resolved form conflicts with nothing. Asked again on the command line, the
    reference variant means the authors' update order and ``max`` heads, which that run (one
    backward, ``min``) did not have: the resume names exactly those three options."""
    ask = ["method_options.variant=reference", "method_options.updates_per_step=2"]
    old = to_dict(apply_overrides(TrainConfig(), ask))
    assert old["agent"]["updates_per_step"] is None and old["env"]["action_repeat"] is None
    old["agent"]["updates_per_step"] = 1  # (what such a file holds)
    (tmp_path / "config.json").write_text(json.dumps(old))
    stored = RunDir(tmp_path).read_config()
    assert stored.agent.updates_per_step is None
    ran = stored.resolved()
    assert (ran.agent.updates_per_step, ran.env.action_repeat, ran.method_options["top_k"]) == (2, 8, 5)
    asked = apply_overrides(TrainConfig(), ask)
    assert resume_conflicts(stored, asked) == [
        "method_options.aux_policy_step: 'skip' -> 'momentum'",
        "method_options.head_select: 'min' -> 'max'",
        "method_options.update_order: 'one_backward' -> 'authors'",
    ]
    assert resume_conflicts(stored, ran) == []
    as_ran = ["method_options.update_order=one_backward", "method_options.head_select=min"]
    assert resume_conflicts(stored, apply_overrides(asked, as_ran)) == []
    # the current layout keeps a set 1, and a set 1 differs from what the variant runs
    one = apply_overrides(asked, [*as_ran, "agent.updates_per_step=1"])
    assert one.agent.updates_per_step == 1
    assert resume_conflicts(stored, one) == ["agent.updates_per_step: 2 -> 1"]
    RunDir(tmp_path / "new").prepare(ran, resume=False)
    written = json.loads((tmp_path / "new" / "config.json").read_text())
    assert written["config_format"] == 2 and RunDir(tmp_path / "new").read_config() == ran
    with pytest.raises(ValueError, match="config_format 7 is not one this sarl reads"):
        train_config_from_dict({**written, "config_format": 7})


def test_resume_conflicts_ignore_exactly_the_resumable_fields():
    base = apply_overrides(TrainConfig(), ["env.backgrounds=folder", "env.video_dir=/data/videos"])
    ok = apply_overrides(
        base,
        [
            "frames=1000",
            "eval_episodes=3",
            "num_threads=1",
            "label=x",
            "checkpoint_every_minutes=1.5",
            "progress=false",
            "device=cpu",
            "env.video_dir=/mnt/davis",
        ],
    )
    assert resume_conflicts(base, ok) == []
    bad = apply_overrides(
        base, ["seed=2", "agent.precision=bf16", "method_options.num_theta=64", "env.backgrounds=davis"]
    )
    assert resume_conflicts(base, bad) == [
        "agent.precision: 'fp32' -> 'bf16'",
        "env.backgrounds: 'folder' -> 'davis'",
        "method_options.num_theta: 256 -> 64",
        "seed: 1 -> 2",
    ]
    # "auto" asks for whatever precision the run started with (fp32 or bf16), never a change;
    # a stored run always holds a concrete one
    auto = apply_overrides(base, ["agent.precision=auto"])
    bf16 = apply_overrides(base, ["agent.precision=bf16"])
    assert resume_conflicts(base, auto) == [] and resume_conflicts(bf16, auto) == []
    assert resume_conflicts(bf16, base) == ["agent.precision: 'bf16' -> 'fp32'"]
    # the resume's config: only an asked "auto" takes the stored precision, nothing else moves
    kept = apply_overrides(auto, ["frames=5000"]).resolved(bf16)
    assert kept.agent.precision == "bf16" and kept.frames == 5000
    assert kept.agent == dataclasses.replace(auto.resolved().agent, precision="bf16")
    assert kept.resolved(bf16) == kept  # (idempotent)
    assert base.resolved(bf16) == base.resolved()  # a concrete ask is not rewritten
    assert auto.resolved().agent.precision == "auto"  # a new run's is the trainer's to decide


def test_status_round_trip_and_bad_state(tmp_path):
    rd = RunDir(tmp_path / "r")
    assert rd.read_status() is None and rd.is_empty()
    rd.write_status("interrupted", frame=800, step=100, total_frames=1000, message="SIGTERM")
    s = rd.read_status()
    assert (s.state, s.frame, s.step, s.total_frames, s.message) == ("interrupted", 800, 100, 1000, "SIGTERM")
    with pytest.raises(ValueError, match="unknown run state 'paused'"):
        rd.write_status("paused", 0, 0, 0)
    (tmp_path / "r" / "status.json").write_text("{not json")
    assert rd.read_status() is None


def _fake_run(root, name="cartpole-swingup/drq/seed1"):
    rd = RunDir(root / name)
    rd.prepare(TrainConfig(method="drq"), resume=False)
    rd.append_meta(
        {"command": ["sarl", "train", "--run-dir", str(rd.path)], "host": "box7", "platform": "Linux"},
        resumed=False,
    )
    rd.write_summary({"run_dir": str(rd.path), "frames": 1000})
    rd.write_status("finished", 1000, 125, 1000)
    rd.eval_csv.write_text("frame,step,background,episode,return,length\n1000,125,train,0,5.0,125\n")
    (rd.checkpoints / "replay-000000.npz").write_bytes(b"a replay chunk")  # no checkpoint: no weights
    return rd


def test_records_export_drops_checkpoints_and_machine_paths_and_never_overwrites(tmp_path):
    runs = tmp_path / "runs"
    rd = _fake_run(runs)
    out = tmp_path / "results"
    assert cli_main(["records", str(runs), "--out", str(out)]) == 0
    dest = out / "cartpole-swingup" / "drq" / "seed1"
    assert sorted(p.name for p in dest.iterdir()) == [
        "config.json",
        "eval.csv",
        "meta.json",
        "status.json",
        "summary.json",
    ]
    meta = json.loads((dest / "meta.json").read_text())
    assert meta["command"] == ["sarl", "train", "--run-dir", "cartpole-swingup/drq/seed1"]
    assert "host" not in meta and meta["platform"] == "Linux"
    assert json.loads((dest / "summary.json").read_text())["run_dir"] == "cartpole-swingup/drq/seed1"
    assert str(tmp_path) not in "".join(p.read_text() for p in dest.iterdir())
    assert cli_main(["records", str(runs), "--out", str(out)]) == 0  # the same again: nothing to do
    rd.eval_csv.write_text("frame,step,background,episode,return,length\n1000,125,train,0,6.0,125\n")
    (rd.path / "invariance.json").write_text('{"invariance_score": 0.5}')  # new since the export
    with pytest.raises(FileExistsError, match="eval.csv exist and differ") as err:
        export_records(rd.path, dest, runs)
    assert "nothing was exported" in str(err.value)
    assert "5.0" in (dest / "eval.csv").read_text()  # the committed record is untouched
    assert not (dest / "invariance.json").exists()  # all or nothing: no mixed record
    assert cli_main(["records", str(runs), "--out", str(out)]) == 2  # named, not half-exported


def test_records_keep_the_figure_a_run_was_drawn_in_only_where_the_records_have_that_figure(tmp_path):
    """invariance.json names the t-SNE figure its run was drawn in (a path beside the runs); the
    exported record keeps that name only if the same figure (same bytes) is in the records, else
    None: a committed record never points at a file that was not committed, or at a different
    drawing that took the name."""
    runs, out = tmp_path / "runs", tmp_path / "results"
    rd = _fake_run(runs)
    figure = runs / "cartpole-swingup" / "tsne_sar_drq.png"
    figure.write_bytes(b"drawing 1")
    record = {"invariance_score": 0.5, "tsne_png": str(figure)}
    (rd.path / "invariance.json").write_text(json.dumps(record))
    run_dest = ("cartpole-swingup", "drq", "seed1")

    def exported(dest_root) -> dict:
        export_records(rd.path, dest_root.joinpath(*run_dest), runs)
        return json.loads(dest_root.joinpath(*run_dest, "invariance.json").read_text())

    # not copied to the records: the name is dropped, the score kept
    assert exported(tmp_path / "a") == {"invariance_score": 0.5, "tsne_png": None}
    # copied (as experiments/sar_vs_drq.sh does before `sarl records`): kept, relative to the records
    (out / "cartpole-swingup").mkdir(parents=True)
    (out / "cartpole-swingup" / "tsne_sar_drq.png").write_bytes(b"drawing 1")
    assert cli_main(["records", str(runs), "--out", str(out)]) == 0
    assert json.loads(out.joinpath(*run_dest, "invariance.json").read_text())["tsne_png"] == (
        "cartpole-swingup/tsne_sar_drq.png"
    )
    # the records hold another drawing under that name: dropped
    (tmp_path / "b" / "cartpole-swingup").mkdir(parents=True)
    (tmp_path / "b" / "cartpole-swingup" / "tsne_sar_drq.png").write_bytes(b"drawing 2")
    assert exported(tmp_path / "b")["tsne_png"] is None
    # a run never drawn (tsne_png None) exports as it is
    (rd.path / "invariance.json").write_text(json.dumps({**record, "tsne_png": None}))
    assert exported(tmp_path / "c")["tsne_png"] is None


def test_records_skip_unfinished_runs(tmp_path, capsys):
    runs = tmp_path / "runs"
    rd = _fake_run(runs)
    rd.write_status("running", 500, 62, 1000)
    assert cli_main(["records", str(runs), "--out", str(tmp_path / "out")]) == 0
    assert "skipped" in capsys.readouterr().out and not (tmp_path / "out").exists()
    assert cli_main(["records", str(runs), "--out", str(tmp_path / "out"), "--all"]) == 0
    assert (tmp_path / "out" / "cartpole-swingup" / "drq" / "seed1" / "eval.csv").exists()


def test_the_cli_prints_setup_errors_as_one_line_and_keeps_the_traceback_of_faults(
    tmp_path, monkeypatch, capsys
):
    import sarl.commands.records as records_cmd
    from sarl.errors import SetupError

    def missing_gl(args):
        raise SetupError("no headless OpenGL backend works; apt-get install libegl1")

    monkeypatch.setattr(records_cmd, "run", missing_gl)
    assert cli_main(["records", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "sarl records: error: no headless OpenGL backend works" in capsys.readouterr().err

    def fault(args):
        raise RuntimeError("CUDA out of memory")  # torch's errors are RuntimeErrors: not bad input

    monkeypatch.setattr(records_cmd, "run", fault)
    with pytest.raises(RuntimeError, match="out of memory"):
        cli_main(["records", str(tmp_path), "--out", str(tmp_path / "o")])


def test_the_run_directory_reads_and_writes_its_evals_wandb_and_invariance_files(tmp_path):
    rd = RunDir(tmp_path / "run")
    assert rd.evals == rd.path / "evals" and rd.wandb == rd.path / "wandb"
    assert rd.read_evals() == [] and rd.read_invariance() is None
    rd.evals.mkdir(parents=True)
    (rd.evals / "unseen_20240102-000000-000000.json").write_text('{"mean_return": 2.0}')
    (rd.evals / "unseen_20240101-000000-000000.json").write_text('{"mean_return": 1.0}')
    (rd.evals / "torn_20240103-000000-000000.json").write_text('{"mean_ret')  # a write cut short
    (rd.evals / "list_20240104-000000-000000.json").write_text("[1, 2]")
    (rd.evals / "unseen_20240101-000000-000000.mp4").write_bytes(b"\0")
    assert rd.read_evals() == [
        ("unseen_20240101-000000-000000.json", {"mean_return": 1.0}),
        ("unseen_20240102-000000-000000.json", {"mean_return": 2.0}),
    ]
    record = {"invariance_score": 0.5, "probe_r2": float("nan"), "created": "now"}
    rd.write_invariance(record)
    assert (rd.path / "invariance.json").read_text() == json.dumps(record, indent=2) + "\n"
    back = rd.read_invariance()
    assert back is not None and back["invariance_score"] == 0.5 and back["created"] == "now"
    (rd.path / "invariance.json").write_text("[]")
    assert rd.read_invariance() is None
