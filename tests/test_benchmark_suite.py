"""The benchmark suite (``avio-bench --suite``): a tiny end-to-end run, its JSON / Markdown /
plot, the aggregation, resuming, the schedulers and bad input."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
import torch
from helpers.tasks import scheduler_task

from avio.cli import run_main
from avio.commands.benchmark import main
from avio.errors import ConfigError
from avio.eval import scheduling, suite
from avio.eval.scheduling import LocalScheduler, RayScheduler
from avio.eval.suite import (
    DEFAULT_NAME,
    METHODS,
    Trial,
    aggregate,
    markdown,
    run_suite,
    spread,
)


def _errors(capsys: pytest.CaptureFixture, argv: list[str]) -> tuple[int, list[str]]:
    """Exit code of ``avio-bench argv`` and its stderr lines."""
    rc = run_main(lambda: main(argv))
    return rc, capsys.readouterr().err.strip().splitlines()


# --------------------------------------------------------------------------- end to end


@pytest.mark.slow  # tracks 2 x 40 frames in child processes: 30-70 s on 2 cores
def test_quick_suite_end_to_end_then_resume(tmp_path: Path, capsys: pytest.CaptureFixture):
    out = tmp_path / "bench"
    argv = ["--suite", "quick", "--out", str(out), "--sequences", DEFAULT_NAME,
            "--methods", "ours", "vo-klt", "--max-frames", "40", "--trials", "1"]
    assert main(argv) == 0
    doc = json.loads((out / "benchmark.json").read_text())
    assert doc["suite"] == "quick" and doc["finished"] is True
    assert doc["machine"]["cpus"] == os.cpu_count() and len(doc["machine"]["load_avg"]) == 3
    assert [s["name"] for s in doc["sequences"]] == [DEFAULT_NAME]
    runs = {r["method"]: r for r in doc["runs"]}
    assert set(runs) == {"ours", "vo-klt"}
    for r in runs.values():
        assert r["status"] == "ok", r
        assert r["frames"] == 40 and r["fps"] > 0 and r["peak_rss_mb"] > 100
        assert r["pid"] != os.getpid()  # tracked in a fresh process
        assert Path(r["trajectory"]).is_file()
    assert 0 < runs["ours"]["ate_sim3_m"] < 0.05 and 0 < runs["ours"]["ate_se3_m"] < 0.05
    # The first 40 frames move 8 mm (the sequence starts still); visual-only tracking has not
    # moved yet, so no alignment exists: the row keeps its speed and says why ATE is missing.
    assert runs["ours"]["path_m"] < 0.02
    vo = runs["vo-klt"]
    assert vo["ate_sim3_m"] is None and "alignment" in vo["evaluation_error"]
    assert runs["ours"]["pid"] != runs["vo-klt"]["pid"]
    assert runs["ours"]["ate_se3_m"] is not None and runs["ours"]["reinitialisations"] == 0
    assert runs["ours"]["init"] in ("static", "dynamic")
    assert {"encode", "frontend", "solver"} <= set(runs["ours"]["stage_ms"])
    assert runs["vo-klt"]["reinitialisations"] is None
    assert runs["ours"]["rpe_1m_m"] is None  # 2 s of a 20 s sequence: too short for 1-m pairs
    agg = {a["method"]: a for a in doc["aggregates"]}
    assert agg["ours"]["ate_se3_m"]["median"] == runs["ours"]["ate_se3_m"]
    assert agg["vo-klt"]["fps"]["n"] == 1 and agg["ours"]["failed"] == 0
    md = (out / "benchmark.md").read_text()
    assert f"| method | mode | {DEFAULT_NAME} | average |" in md
    assert f"| ours | VIO, SE(3) | {runs['ours']['ate_se3_m']:.3f} |" in md
    assert "| vo-klt | VO, Sim(3)† | – | – |" in md
    assert f"- vo-klt x {DEFAULT_NAME} seed 0: sim3 alignment" in md  # why it is missing
    assert "## Frames/s" in md
    assert (out / "ate_vs_fps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()

    assert main(argv) == 0  # everything finished: nothing runs again
    err = capsys.readouterr().err
    assert "resume: 2 of 2 runs already finished" in err
    again = json.loads((out / "benchmark.json").read_text())
    assert [r["pid"] for r in again["runs"]] == [r["pid"] for r in doc["runs"]]


# --------------------------------------------------------------------------- aggregation


def _row(method: str, seq: str, seed: int, **values: object) -> dict:
    row = {"method": method, "sequence": seq, "seed": seed, "config_digest": "x",
           "status": "ok", "ate_se3_m": None, "ate_sim3_m": None, "rpe_1m_m": None,
           "fps": 1.0, "peak_rss_mb": 500.0, "reinitialisations": 0, "wall_s": 1.0,
           "stage_ms": {}}
    row.update(values)
    return row


def test_spread_median_quartiles_and_missing_values():
    s = spread([0.3, None, 0.1, 0.2, float("nan")])
    assert s == {"median": 0.2, "min": 0.1, "max": 0.3, "q1": pytest.approx(0.15),
                 "q3": pytest.approx(0.25), "n": 3}
    assert spread([None, None]) is None
    assert spread([4.0, 1.0])["median"] == 2.5


def test_aggregate_groups_trials_and_counts_failures():
    runs = [_row("ours", "a", 0, ate_se3_m=0.3, stage_ms={"solver": 10.0}),
            _row("ours", "a", 1, ate_se3_m=0.1, stage_ms={"solver": 30.0}),
            _row("ours", "a", 2, ate_se3_m=0.2, stage_ms={"solver": 20.0}),
            {"method": "ours", "sequence": "a", "seed": 3, "status": "failed", "error": "boom"},
            _row("ours", "b", 0, ate_se3_m=1.0, fps=4.0)]
    agg = {(a["method"], a["sequence"]): a for a in aggregate(runs)}
    a = agg["ours", "a"]
    assert a["trials"] == 4 and a["failed"] == 1
    assert (a["ate_se3_m"]["median"], a["ate_se3_m"]["min"], a["ate_se3_m"]["max"]) == (
        0.2, 0.1, 0.3)
    assert a["stage_ms"]["solver"]["median"] == 20.0
    assert a["ate_sim3_m"] is None  # no values: None, not 0
    assert agg["ours", "b"]["fps"]["median"] == 4.0 and agg["ours", "b"]["trials"] == 1


def test_markdown_table_one_row_per_method_vo_rows_by_sim3():
    runs = [_row("ours", "a", 0, ate_se3_m=0.2, ate_sim3_m=0.9, fps=5.0),
            _row("ours", "a", 1, ate_se3_m=0.4, ate_sim3_m=0.9, fps=7.0),
            _row("ours", "b", 0, ate_se3_m=0.6, ate_sim3_m=0.9, fps=3.0),
            _row("vo-klt", "a", 0, ate_se3_m=5.0, ate_sim3_m=0.05, fps=20.0),
            {"method": "vo-klt", "sequence": "b", "seed": 0, "status": "failed",
             "error": "EvaluationError: no overlap"}]
    doc = {"suite": "quick", "trials": 2, "seeds": [0, 1], "max_frames": None, "threads": 2,
           "device": "cpu", "machine": {"cpus": 2, "load_avg": [1.0, 1.0, 1.0]},
           "methods": ["ours", "vo-klt"], "sequences": [{"name": "a"}, {"name": "b"}],
           "notes": ["MH_01 not found: skipped"], "runs": runs, "aggregates": aggregate(runs)}
    md = markdown(doc)
    assert "| method | mode | a | b | average |" in md
    # ours: SE(3) medians 0.3 (0.2-0.4) and 0.6, average 0.45
    assert "| ours | VIO, SE(3) | 0.300 (0.200–0.400) | 0.600 | 0.450 |" in md
    # vo-klt: Sim(3), the failed cell marked, the average over the one cell it has
    assert "| vo-klt | VO, Sim(3)† | 0.050 | failed | 0.050 (1 of 2) |" in md
    assert "| ours | VIO, SE(3) | 6.0 (5.0–7.0) | 3.0 | 4.5 |" in md  # frames/s table
    assert "vo-klt x b seed 0: EvaluationError: no overlap" in md
    assert "MH_01 not found: skipped" in md


# --------------------------------------------------------------------------- resume


class _Recorder:
    """A scheduler that records the tasks and returns a made-up finished row for each."""

    def __init__(self) -> None:
        self.tasks: list[Trial] = []

    def run(self, fn, tasks):  # noqa: ANN001, ANN201 - the Scheduler protocol
        self.tasks += tasks
        for i, t in enumerate(tasks):
            yield i, (_row(t.method, t.sequence, t.seed, config_digest=t.key()["config_digest"],
                           ate_se3_m=0.1, ate_sim3_m=0.1, fps=2.0), None)


def test_resume_skips_finished_runs_and_reruns_failed_or_changed(
        tmp_path: Path, capsys: pytest.CaptureFixture):
    seqs = [suite.SuiteSequence("s", str(tmp_path), "user")]
    trials = suite.plan_trials(["ours"], seqs, trials=3, max_frames=50)
    assert [t.seed for t in trials] == [0, 1, 2]
    info = {"suite": "quick", "methods": ["ours"], "sequences": [{"name": "s"}], "trials": 3,
            "seeds": [0, 1, 2], "max_frames": 50, "threads": 2, "device": "cpu", "notes": [],
            "machine": {"cpus": 2, "load_avg": [0.0, 0.0, 0.0]}}
    finished = _row("ours", "s", 0, config_digest=trials[0].key()["config_digest"], pid=1)
    failed = {**trials[1].key(), "status": "failed", "error": "killed"}
    other = _row("vo-klt", "s", 0, pid=2)  # not in this plan: kept, not aggregated
    (tmp_path / "benchmark.json").write_text(json.dumps({"runs": [finished, failed, other]}))
    rec = _Recorder()
    doc = run_suite(trials, tmp_path, rec, info)
    assert [t.seed for t in rec.tasks] == [1, 2]
    assert "resume: 1 of 3 runs already finished" in capsys.readouterr().err
    assert [r["seed"] for r in doc["runs"][:3]] == [0, 1, 2] and doc["runs"][0]["pid"] == 1
    assert doc["runs"][3]["method"] == "vo-klt"
    assert [a["method"] for a in doc["aggregates"]] == ["ours"]
    assert doc["aggregates"][0]["trials"] == 3 and doc["aggregates"][0]["failed"] == 0
    # another config (all frames instead of 50) is another run: nothing is skipped
    rec2 = _Recorder()
    run_suite(suite.plan_trials(["ours"], seqs, trials=3), tmp_path, rec2, info)
    assert len(rec2.tasks) == 3


def test_trial_key_depends_on_config_not_on_output_folder():
    a = Trial("ours", "s", "x", 0, max_frames=10, trajectory_dir="out1")
    assert a.key() == Trial("ours", "s", "x", 0, max_frames=10, trajectory_dir="out2").key()
    assert a.key() != Trial("ours", "s", "x", 1, max_frames=10).key()
    assert a.key()["config_digest"] != Trial("ours", "s", "x", 0).key()["config_digest"]
    assert a.key()["config_digest"] != Trial("ours-torch", "s", "x", 0, 10).key()["config_digest"]
    assert Trial("vo-klt", "s", "x", 3).tracking_config().seed == 3
    vio = Trial("classic", "s", "x", 4).tracking_config()
    assert (vio.tracking.seed, vio.imu_bias, vio.tracking.max_keyframe_gap) == (4, "random-walk",
                                                                               3)


# --------------------------------------------------------------------------- schedulers


def test_local_scheduler_runs_each_task_in_a_fresh_process_and_isolates_failures():
    tasks = ["pid", "raise", "die", "pid"]
    got = dict(LocalScheduler(workers=2).run(scheduler_task, tasks))
    assert sorted(got) == [0, 1, 2, 3]
    (pid0, e0), (pid3, e3) = got[0], got[3]
    assert e0 is None and e3 is None and pid0 != pid3 and os.getpid() not in (pid0, pid3)
    assert got[1] == (None, "DataError: some/file.csv: bad row")
    assert got[2][0] is None and "process died" in got[2][1]


def test_ray_missing_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture,
                                        monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ConfigError, match=r"--ray needs `pip install avio\[ray\]`"):
        scheduling.import_ray()
    rc, err = _errors(capsys, ["--suite", "quick", "--out", str(tmp_path), "--ray"])
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: --ray needs")


class _FakeRay:
    """Just enough of ray's API to drive RayScheduler in this process."""

    def __init__(self) -> None:
        self.init_args: dict = {}
        self.options: dict = {}

    def init(self, **kwargs: object) -> None:
        self.init_args = kwargs

    def remote(self, **options: object):  # noqa: ANN201
        self.options = options

        def wrap(fn):  # noqa: ANN001, ANN202
            return type("Remote", (), {"remote": staticmethod(lambda *a: _Ref(fn(*a)))})
        return wrap

    def wait(self, pending: list, num_returns: int = 1) -> tuple[list, list]:
        return pending[:num_returns], pending[num_returns:]

    def get(self, ref: _Ref) -> object:
        return ref.value


class _Ref:
    """An object ref of the fake ray: the task's reply, computed eagerly."""

    def __init__(self, value: object) -> None:
        self.value = value


def test_ray_scheduler_one_fresh_worker_per_task(monkeypatch: pytest.MonkeyPatch):
    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    sched = RayScheduler("ray://head:10001")
    assert fake.init_args["address"] == "ray://head:10001" and fake.options == {"max_calls": 1}
    got = dict(sched.run(lambda x: 10 // x, [2, 0]))
    assert got[0] == (5, None) and got[1] == (None, "ZeroDivisionError: integer division or "
                                                    "modulo by zero")


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(("extra", "says"), [
    (["--methods", "ours", "best"], "unknown method 'best'"),
    (["--data", "no/such/folder"], "no/such/folder: --data folder not found"),
    (["--device", "cuda"], "--device cuda: torch"),
    (["--device", "tpu"], "unknown device 'tpu'"),
    (["--sequences", "nope"], "unknown sequence 'nope'"),
    (["--trials", "0"], "--trials, --threads and --workers must be >= 1"),
])
def test_bad_suite_input_is_one_error_line_and_exit_2(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      extra: list[str], says: str):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # cuda: refused anywhere
    rc, err = _errors(capsys, ["--suite", "quick", "--out", str(tmp_path / "o"), *extra])
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("error: ") and says in err[0]
    assert not (tmp_path / "o").exists()  # nothing ran


def test_suite_options_without_suite_are_refused(capsys: pytest.CaptureFixture):
    with pytest.raises(SystemExit) as exc:
        main(["--trials", "3"])
    assert exc.value.code == 2 and "--trials apply to --suite only" in capsys.readouterr().err


def test_stage_benchmarks_still_run_without_suite(tmp_path: Path):
    assert main(["--only", "preintegration", "--json", str(tmp_path / "b.json")]) == 0
    res = json.loads((tmp_path / "b.json").read_text())
    assert res["machine"]["torch_threads"] == 1 and res["preintegration"]["intervals"] == 10


def test_every_method_of_the_issue_is_there():
    assert set(METHODS) == {"ours", "ours-random-walk", "ours-torch", "classic", "vo-learned",
                            "vo-klt", "openvins"}
    assert [n for n, m in METHODS.items() if m.peer is not None] == ["openvins"]
    assert METHODS["classic"].frontend == "klt" and METHODS["classic"].imu_bias == "random-walk"
    assert METHODS["ours-torch"].backend == "torch"
    assert {m.align for m in METHODS.values() if m.mode == "vo"} == {"sim3"}


def test_real_data_discovery_and_the_quick_suite_note(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch):
    for rel in ("euroc/A/mav0/cam0/data.csv", "euroc/A/mav0/state_groundtruth_estimate0/data.csv",
                "euroc/B/mav0/cam0/data.csv", "imu_gt/C/mav0/imu0/data.csv"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("#\n")
    seqs, notes = suite.real_sequences(tmp_path)
    assert [(s.name, s.source) for s in seqs] == [("A", "real")]
    assert notes == ["euroc/: 1 folder(s) with no ground truth skipped (B)",
                     "imu_gt/: 1 folder(s) with no camera images skipped (C)"]
    monkeypatch.setenv("AVIO_SHARED_DATA", str(tmp_path))
    full, _ = suite.suite_sequences("full", only=["A"])  # nothing else is rendered
    assert [s.name for s in full] == ["A"]
    quick, notes = suite.suite_sequences("quick", data=[str(tmp_path / "euroc" / "A")], only=[])
    assert quick == [] and notes == [f"{suite.MH01} not found in the real data folder: skipped"]
