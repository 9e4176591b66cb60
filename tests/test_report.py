"""fjrc-report's job around the runs: how it makes them (composed in one process by default, over
processes on request), where their output goes, what the user sees (one bar on a terminal, a line a
run elsewhere, a failing run's reason), Ctrl-C, unfinished runs. The runs are made up here."""

from __future__ import annotations

import dataclasses
import fcntl
import io
import json
import os
import struct
import sys
import termios
from pathlib import Path

import pytest

from fjrc_controller.experiment import ablation, report

FAKE_METRICS = {
    "cartesian_error_rms_m": 1.0e-3,
    "cartesian_error_max_m": 2.0e-3,
    "torque_max_nm": [1.0, 7000.0, 3.0, 4.0, 5.0, 6.0],
    "l2_gain_ratio": None,
    "certified_fraction": None,
}


class FakeRuns:
    """Stands in for fjrc-run's main: records each call, prints like a run, writes metrics.json
    unless told to fail with an exit code."""

    def __init__(self, fail: dict[str, int] | None = None) -> None:
        self.calls: list[list[str]] = []
        self.fail = fail or {}

    def __call__(self, args: list[str]) -> int:
        self.calls.append(list(args))
        out = Path(args[args.index("--out") + 1])
        law = args[args.index("--law") + 1]
        print(f"fjrc-run: a run with {law}")
        os.write(2, b"[INFO] [1.0] [fjrc_sim]: as rcutils writes it, to file descriptor 2\n")
        if law in self.fail:
            os.write(2, b"[FATAL] [2.0] [fjrc_sim]: simulation diverged, stopping: made up\n")
            print("fjrc-run: failed: {'fjrc_sim': 1}", file=sys.stderr)
            return self.fail[law]
        (out / "metrics.json").write_text(json.dumps(FAKE_METRICS))
        return 0


@pytest.fixture()
def fake_runs(monkeypatch):
    def install(**kwargs) -> FakeRuns:
        fake = FakeRuns(**kwargs)
        monkeypatch.setattr(report, "run_main", fake)
        return fake

    return install


def report_args(tmp_path: Path, *extra: str) -> list[str]:
    runs = str(tmp_path / "runs")
    return ["--runs", runs, "--scenarios", "nominal", "--laws", "ct_rigid", "pd_gravity", *extra]


@pytest.mark.parametrize(
    "extra, in_process", [((), True), (("--in-process",), True), (("--processes",), False)]
)
def test_runs_are_composed_in_one_process_unless_processes_are_asked_for(
    tmp_path, fake_runs, capfd, extra, in_process
):
    fake = fake_runs()
    assert report.main(report_args(tmp_path, *extra)) == 0
    assert [call[call.index("--law") + 1] for call in fake.calls] == ["ct_rigid", "pd_gravity"]
    assert all(("--in-process" in call) == in_process for call in fake.calls)
    out, err = capfd.readouterr()
    # what the runs printed went to their logs, not to the user
    assert "a run with" not in out + err and "file descriptor 2" not in out + err
    log = (tmp_path / "runs" / "nominal_ct_rigid" / "logs" / report.RUN_LOG).read_text()
    assert "fjrc-run: a run with ct_rigid" in log and "as rcutils writes it" in log
    # not a terminal: a plain line a run, then the table and where it is
    lines = [line for line in err.splitlines() if line.startswith("fjrc-report: run ")]
    assert len(lines) == 2 and lines[1].startswith("fjrc-report: run 2/2 nominal/pd_gravity made in ")
    assert "| nominal | ct_rigid | 1.0000 | 2.0000 | 7000 (2) |" in out
    assert f"the table in {tmp_path / 'runs' / 'results.md'}" in out


def test_processes_and_in_process_exclude_each_other(tmp_path, fake_runs):
    fake_runs()
    with pytest.raises(SystemExit) as exit_:
        report.main(report_args(tmp_path, "--in-process", "--processes"))
    assert exit_.value.code == 2


def test_a_failing_run_says_why_and_the_job_goes_on(tmp_path, fake_runs, capfd):
    fake = fake_runs(fail={"ct_rigid": 1})
    assert report.main(report_args(tmp_path)) == 1  # a run without a result
    assert len(fake.calls) == 2
    _, err = capfd.readouterr()
    logs = tmp_path / "runs" / "nominal_ct_rigid" / "logs"
    assert (
        "fjrc-report: nominal/ct_rigid exited 1 (no metrics): "
        "[FATAL] [2.0] [fjrc_sim]: simulation diverged, stopping: made up" in err
    )
    assert f"its logs: {logs}" in err
    assert "no result for nominal/ct_rigid" in err


def test_ctrl_c_in_a_run_stops_the_job_and_an_unfinished_run_is_made_again(tmp_path, fake_runs, capfd):
    fake = fake_runs(fail={"ct_rigid": report.INTERRUPTED})
    assert report.main(report_args(tmp_path)) == report.INTERRUPTED
    assert len(fake.calls) == 1  # pd_gravity not started
    assert "fjrc-report: interrupted; the finished runs stay in" in capfd.readouterr().err
    unfinished = tmp_path / "runs" / "nominal_ct_rigid"
    (unfinished / "bag").mkdir()
    fake = fake_runs()
    assert report.main(report_args(tmp_path)) == 0
    assert len(fake.calls) == 2 and not (unfinished / "bag").exists()
    assert f"discarding the unfinished run in {unfinished}" in capfd.readouterr().err
    fake = fake_runs()
    assert report.main(report_args(tmp_path)) == 0 and fake.calls == []  # both reused


def test_output_to_takes_pythons_and_the_file_descriptors_writes(tmp_path, capfd):
    log = tmp_path / "log"
    with report.output_to(log):
        print("from print")
        print("from sys.stderr", file=sys.stderr)
        os.write(1, b"from fd 1\n")
        os.write(2, b"from fd 2\n")
    print("after")
    out, err = capfd.readouterr()
    assert log.read_text().splitlines() == ["from print", "from sys.stderr", "from fd 1", "from fd 2"]
    assert out == "after\n" and err == ""


class Clock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


def test_time_left_counts_made_and_reused_runs_by_their_own_mean(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(report.time, "monotonic", clock)
    stream = io.StringIO()  # not a terminal: plain lines
    steps = [("a", "x", True), ("b", "x", False), ("c", "x", True), ("d", "x", False)]
    progress = report.Progress(steps, stream)
    progress.start(0)
    assert progress.left_s() is None  # no run made yet
    clock.now_s += 10.0
    progress.finished("ok")
    progress.start(1)
    assert progress.left_s() == pytest.approx(10.0)  # c: 10 s; b and d: reused, none timed yet
    clock.now_s += 2.0
    progress.finished("ok")
    progress.start(2)
    clock.now_s += 4.0
    assert progress.left_s() == pytest.approx(6.0 + 2.0)  # c's 10 s less the 4 s it has run, d's 2 s
    progress.close()
    lines = stream.getvalue().splitlines()
    assert lines == [
        "fjrc-report: run 1/4 a/x made in 10 s: ok (00:10 elapsed, 00:10 left)",
        "fjrc-report: run 2/4 b/x reused: ok (00:12 elapsed, 00:12 left)",
    ]


def test_on_a_terminal_the_job_is_one_bar(monkeypatch):
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    stream = os.fdopen(slave, "w")
    try:
        steps = [("nominal", "ct_hinf", True), ("payload_0kg", "pd_gravity", True)]
        progress = report.Progress(steps, stream)
        progress.start(0)
        progress.finished("ok")
        progress.start(1)
        progress.note("a note above the bar")
        progress.close()
        stream.flush()
        os.set_blocking(master, False)
        shown = os.read(master, 65536).decode()
    finally:
        stream.close()
        os.close(master)
    frames = [frame.strip() for frame in shown.replace("\n", "\r").split("\r") if frame.strip()]
    assert "fjrc-report: run " not in shown  # no plain lines
    first = [f for f in frames if f.startswith("run 1/2 nominal/ct_hinf ")]
    assert any("0%|" in f and "elapsed, ? left" in f for f in first), frames
    assert any(f.startswith("run 2/2 payload_0kg/pd_gravity") and " 50%|" in f for f in frames), frames
    assert "a note above the bar" in frames


def test_two_conditions_give_twice_the_rows_each_run_in_the_directory_of_its_condition(
    tmp_path, fake_runs, capfd
):
    condition = tmp_path / "dry.yaml"
    condition.write_text("fjrc_sim:\n  ros__parameters:\n    hold:\n      bandwidth_hz: 8.0\n")
    fake = fake_runs()
    assert report.main(report_args(tmp_path, "--conditions", "ideal", str(condition))) == 0
    conditions = [call[call.index("--conditions") + 1] for call in fake.calls]
    assert conditions == ["ideal"] * 2 + [str(condition)] * 2
    runs = tmp_path / "runs"
    assert [Path(call[call.index("--out") + 1]) for call in fake.calls] == [
        runs / "nominal_ct_rigid",
        runs / "nominal_pd_gravity",
        runs / "dry" / "nominal_ct_rigid",
        runs / "dry" / "nominal_pd_gravity",
    ]
    text = (runs / "results.md").read_text()
    header, *rows = [line for line in text.splitlines() if line.startswith("| ")]
    assert header.startswith("| condition | scenario | law | RMS tool error [mm] |")
    assert [row.split("|")[1:4] for row in rows] == [
        [" ideal ", " nominal ", " ct_rigid "],
        [" ideal ", " nominal ", " pd_gravity "],
        [" dry ", " nominal ", " ct_rigid "],
        [" dry ", " nominal ", " pd_gravity "],
    ]
    assert "#### Condition ideal" in text and "#### Condition dry" in text
    _, err = capfd.readouterr()
    assert "run 4/4 dry/nominal/pd_gravity made in " in err
    fake = fake_runs()
    assert report.main(report_args(tmp_path, "--conditions", "ideal", str(condition))) == 0
    assert fake.calls == []  # every run of both conditions reused


def test_with_the_ideal_condition_alone_the_table_has_its_rows_and_the_claims_no_condition_heading(
    tmp_path, fake_runs
):
    fake_runs()
    assert report.main(report_args(tmp_path)) == 0
    text = (tmp_path / "runs" / "results.md").read_text()
    assert len([line for line in text.splitlines() if line.startswith("| ideal | nominal |")]) == 2
    assert "#### Condition" not in text


def test_an_unknown_condition_is_refused_by_name_before_any_run(tmp_path, fake_runs, capfd):
    fake = fake_runs()
    assert report.main(report_args(tmp_path, "--conditions", "ideal", "wet_floor")) == 2
    assert fake.calls == []
    err = capfd.readouterr().err
    assert "no condition 'wet_floor'" in err and "available: ideal, practical" in err


def test_the_ablation_is_a_section_of_the_results_and_collect_only_reuses_its_runs(
    tmp_path, fake_runs, monkeypatch
):
    """The ablation's machinery around its runs (those are made up here: tests/test_ablation.py
    runs the closed loop): every row x scenario x law, its table in results.md, ablation.json."""
    made = []

    def made_up_case(case):
        made.append(case)
        return {
            **dataclasses.asdict(case),
            "outcome": "stable",
            "tool_rms_m": 1.0e-4,
            "tool_max_m": 2.0e-4,
            "torque_rate_rms_percent": [0.5, 0.25, 0, 0, 0, 0],
        }

    monkeypatch.setattr(ablation, "run_case", made_up_case)
    fake_runs()
    args = report_args(tmp_path, "--ablation", "--ablation-processes", "0")
    assert report.main(args) == 0
    rows = [group.name for group in ablation.ABLATION_GROUPS]
    expected = [
        (row, scenario, law)
        for scenario in ablation.ABLATION_SCENARIOS
        for law in ("ct_rigid", "pd_gravity")
        # practical.yaml has controller parameters ("gains"); each group alone, then all but it
        for row in [
            "ideal",
            "gains",
            *rows,
            *[f"all_but_{name}" for name in rows if name != "encoders"],
            "practical",
        ]
    ]
    assert [(case.row, case.scenario, case.law) for case in made] == expected
    runs = tmp_path / "runs"
    text = (runs / "results.md").read_text()
    section = text[text.index("### Ablation: each non-ideality of the practical condition alone") :]
    nominal_rows = [line for line in section.splitlines() if line.startswith("| nominal | ")]
    assert len(nominal_rows) == len(expected) // 2
    assert "| inertia_plus_30 | pd_gravity | friction | 0.1000 | 0.2000 | 0.5000 (1) | stable |" in section
    assert len(json.loads((runs / "ablation.json").read_text())) == len(expected)
    made.clear()
    assert report.main(report_args(tmp_path, "--ablation", "--collect-only")) == 0
    assert made == [] and section in (runs / "results.md").read_text()
