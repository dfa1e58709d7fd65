"""The files each experiment writes: telemetry.csv, summary.json, figures, recording.rrd, report.md."""
from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from server.cli.experiment import NAMES
from server.records.telemetry_csv import read_telemetry_csv, telemetry_columns
from sim import experiments as ex

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_cli_names_are_the_experiments() -> None:
    assert NAMES == ex.NAMES == tuple(ex.experiments())


def test_progress_bar_on_stderr(quick_all: tuple[Path, object]) -> None:
    _, proc = quick_all
    assert "experiments" in proc.stderr and "step" in proc.stderr  # tqdm's bar
    assert "report:" in proc.stdout


@pytest.mark.parametrize("name", NAMES)
def test_csv_header_is_the_schema_and_rows_per_run(quick_all: tuple[Path, object], name: str) -> None:
    out, _ = quick_all
    with (out / name / "telemetry.csv").open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        gliders = [row[0] for row in reader]
    assert header == telemetry_columns()
    runs = ex.experiments(quick=True)[name]
    assert sorted(set(gliders)) == sorted(r.glider for r in runs)
    for r in runs:
        assert gliders.count(r.glider) == r.steps


def test_csv_round_trips_into_telemetry(quick_all: tuple[Path, object]) -> None:
    out, _ = quick_all
    records = list(read_telemetry_csv(out / "estimator" / "telemetry.csv"))
    assert len(records) == ex.providers(quick=True)["sec51"].steps
    assert [r.seq for r in records] == list(range(len(records)))
    assert all(r.estimate.order == 5 and len(r.estimate.a) == 5 for r in records)
    assert records[-1].mode == "manual" and records[-1].mpc.status == "off"


def test_csv_carries_each_runs_measured_cost(quick_all: tuple[Path, object]) -> None:
    """cost.* is what the vehicle would have published: Eq. (44) of the run's commands so far (one setting)."""
    from control.energy import inner_mass_work_j

    out, _ = quick_all
    records = list(read_telemetry_csv(out / "weight-sweep" / "telemetry.csv"))
    run = [r for r in records if r.glider == records[-1].glider]
    u = [r.u_m for r in run]
    assert run[-1].cost.since_t_s == 0.0 and run[-1].cost.energy_j == pytest.approx(inner_mass_work_j(u), rel=1e-9)
    assert run[-1].cost.energy_60s_j <= run[-1].cost.energy_j and run[-1].cost.rms_err_rad > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_summary_and_figures(quick_all: tuple[Path, object], name: str) -> None:
    out, _ = quick_all
    summary = json.loads((out / name / "summary.json").read_text())
    assert summary["experiment"] == name and summary["quick"] is True and summary["seed"] == 0
    assert summary["figures"]
    for fig in summary["figures"]:
        data = (out / name / fig).read_bytes()
        assert data[:8] == PNG_MAGIC
        assert 5_000 < len(data) < 400_000, (fig, len(data))
        assert re.match(r"fig\d\d", fig), fig  # the paper's figure number leads the name


def test_rerun_recording_readable(quick_all: tuple[Path, object]) -> None:
    from rerun.chunk import RrdReader

    out, _ = quick_all
    for name in NAMES:
        assert (out / name / "recording.rrd").stat().st_size > 10_000
    reader = RrdReader(str(out / "estimator" / "recording.rrd"))
    assert [b.application_id for b in reader.blueprints()] == ["glider_steering"]   # the default layout
    assert [r.recording_id for r in reader.recordings()] == ["experiment-estimator-seed0"]
    store = reader.stream().collect()
    df = store.reader(index="sim_time", contents="/glider/**", fill_latest_at=False).to_pandas()
    col = "/glider/sec51/yaw_rad:Scalars:scalars"
    assert col in df.columns
    yaw = np.array([v[0] for v in df[col].dropna()])
    assert yaw.size == ex.providers(quick=True)["sec51"].steps
    csv_yaw = np.array([r.yaw_rad for r in read_telemetry_csv(out / "estimator" / "telemetry.csv")])
    np.testing.assert_allclose(yaw, csv_yaw, rtol=0, atol=1e-12)


def test_report_links_resolve(quick_all: tuple[Path, object]) -> None:
    out, _ = quick_all
    text = (out / "report.md").read_text()
    for table in ("Table 4", "Table 5", "Table 6"):
        assert table in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) >= 19
    for link in links:
        assert (out / link).is_file(), link
