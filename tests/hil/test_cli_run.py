"""`hil run`: JSON output, exit codes 0/1/2, errors named."""

from __future__ import annotations

import json

import pytest

from hil.cli import EXIT_CODES, main


def test_json_output_and_exit_code_follow_the_verdict(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:  # type: ignore[no-untyped-def]
    rc = main(["run", "balance", "--backend", "native", "--set", "duration=0.5 s",
               "--out", str(tmp_path), "--json"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert {"verdict", "backend", "mode", "metrics", "trace", "reasons"} <= set(out)
    assert out["backend"] == "native" and out["mode"] == "lockstep"
    assert rc == EXIT_CODES[out["verdict"]]
    assert (tmp_path / out["trace"].split("/")[-1] / "trace.npz").is_file()


def test_controller_and_seed_overrides(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    main(["run", "balance", "--backend", "native", "--controller", "pid", "--seed", "5",
          "--set", "duration=0.3 s", "--out", str(tmp_path), "--json"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["controller"] == "pid" and out["seed"] == 5


def test_human_summary(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    main(["run", "balance", "--backend", "native", "--set", "duration=0.3 s",
          "--out", str(tmp_path)])  # fmt: skip
    text = capsys.readouterr().out
    assert "verdict:" in text and "trace:" in text


def test_bad_override_and_missing_port_exit_2(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    assert main(["run", "balance", "--set", "duration=-1", "--out", str(tmp_path)]) == 2
    assert "duration" in capsys.readouterr().err
    assert main(["run", "balance", "--backend", "serial", "--out", str(tmp_path)]) == 2
    assert "port" in capsys.readouterr().err


def test_heartbeat_is_for_the_serial_back_end(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    assert main(["run", "balance", "--heartbeat", "/dev/shm/x", "--out", str(tmp_path)]) == 2
    assert "--heartbeat" in capsys.readouterr().err
