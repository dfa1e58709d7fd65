"""server.records.rerun_live.RerunWorker: a closed dive's Rerun stream lets its threads go, its .rrd complete."""
from __future__ import annotations

import os
from pathlib import Path

from rerun.chunk import RrdReader
from support import wait_for

from server.records.rerun_live import RerunLive, RerunOptions, RerunWorker
from server.schema import Estimate, MpcInfo, Telemetry


def _record(seq: int) -> Telemetry:
    return Telemetry(glider="sg-1", source="sim", seq=seq, t_s=0.1 * seq, wall_time=1.7e9 + 0.1 * seq,
                     yaw_rad=0.01 * seq, roll_rad=None, pitch_rad=-0.5, depth_m=float(seq), ref_yaw_rad=0.2,
                     u_m=1e-4 * seq, mode="auto", w1=1.0, w2=0.1,
                     estimate=Estimate(order=2, a=[0.5, -0.25], b=[-0.1, -0.2], cov_trace=3.0),
                     mpc=MpcInfo(status="solved", solve_us=40.0))


def _threads(name: str) -> int:
    """Threads of this process whose name starts with ``name`` (Rerun names its own: ``file_writer``, ...)."""
    count = 0
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            count += (task / "comm").read_text().startswith(name)
        except OSError:  # the thread ended meanwhile
            pass
    return count


def test_closed_dives_free_their_stream_threads_and_keep_every_row(tmp_path: Path) -> None:
    """Dropping a stream only disconnected it: each dive ever recorded kept its stream's batcher thread (and
    more) for the life of the process. After the close, only the batcher of the blueprint stream that Rerun
    makes for each dive's default blueprint is left (nothing here can free it), and every .rrd holds its rows."""
    batchers_before = _threads("ChunkBatcher")
    worker = RerunWorker(RerunLive(RerunOptions(mode="off")).start(), period_s=0.1)
    try:
        dives = [f"d{i}" for i in range(8)]
        for dive in dives:
            worker.open(dive, "sg-1", tmp_path / f"{dive}.rrd")
        wait_for(lambda: _threads("ChunkBatcher") >= batchers_before + 2 * len(dives), what="the dives' batchers")
        for dive in dives:
            worker.rows({dive: [_record(seq) for seq in range(5)]})
            worker.close(dive)
        wait_for(lambda: _threads("ChunkBatcher") <= batchers_before + len(dives),
                 what="the closed dives' batchers to end")
    finally:
        worker.stop()
    for dive in dives:
        store = RrdReader(str(tmp_path / f"{dive}.rrd")).stream().collect()
        df = store.reader(index="sim_time", contents="/glider/**", fill_latest_at=False).to_pandas()
        assert len(df["/glider/sg-1/yaw_rad:Scalars:scalars"].dropna()) == 5, dive
