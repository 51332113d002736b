"""run_stage: a failure becomes one line naming the case, the stage and the frame, and a record."""

from types import SimpleNamespace

import pytest

from heartmodel.errors import StageError
from heartmodel.stage import failure_marker, run_stage


def fake_snakemake(tmp_path, **wildcards):
    return SimpleNamespace(wildcards=SimpleNamespace(items=lambda: wildcards.items()), log=[str(tmp_path / "x.log")],
                           threads=1, config={"results": str(tmp_path / "results")})


def test_a_per_case_stage_names_the_frame_it_failed_on(tmp_path, capsys):
    def body(ctx):
        for frame in ("00", "01", "02"):
            ctx.frame = frame
            if frame == "02":
                raise StageError("label map is empty: nothing to register")

    with pytest.raises(SystemExit):
        run_stage(fake_snakemake(tmp_path, case="beating"), "register_frames", body)
    expected = "case 'beating' stage 'register_frames' frame 02: label map is empty: nothing to register"
    assert expected in capsys.readouterr().err
    marker = failure_marker(tmp_path / "results", "beating", "register_frames")   # one record per job
    assert marker.read_text().strip() == expected


def test_a_per_frame_stage_names_its_frame_and_keeps_the_traceback(tmp_path, capsys):
    def body(ctx):
        raise ValueError("bad spacing")

    with pytest.raises(SystemExit):
        run_stage(fake_snakemake(tmp_path, case="scan", frame="03"), "segment", body)
    assert "case 'scan' stage 'segment' frame 03: ValueError: bad spacing" in capsys.readouterr().err
    assert failure_marker(tmp_path / "results", "scan", "segment", "03").exists()
    assert "Traceback" in (tmp_path / "x.log").read_text()
