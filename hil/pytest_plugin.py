"""pytest plugin: HIL checks written as ordinary pytest tests.

Registered through the `pytest11` entry point `bicycle_hil`, so any project with
bicycle-hil installed gets the options and fixtures without a conftest:

    def test_pid_keeps_upright(hil_scenario, hil_run):
        rec = hil_run(hil_scenario("balance", controller="pid", duration="3 s"))
        assert rec.metrics["fell"] is False

Options: `--hil-backend native|virtual|serial` (default native), `--hil-mode
lockstep|realtime` (default: lockstep, realtime for serial), `--hil-port` (required
by serial), `--hil-firmware` (ELF for virtual), `--hil-keep-plots` (PNG/SVG per run;
off by default because plotting costs more than a short native run).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import pytest
from pydantic import BaseModel, ConfigDict, Field

from hil.report import RunRecord
from hil.scenario import (
    Scenario,
    ScenarioError,
    apply_overrides,
    read_yaml,
    resolve_source,
    set_path,
)

Backend = Literal["native", "virtual", "serial"]
Mode = Literal["lockstep", "realtime"]


class HilOptions(BaseModel):
    """The back-end the session's HIL tests run on (from the command line)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Backend = "native"
    mode: Mode = "lockstep"
    port: str | None = None
    firmware: Path | None = None
    plots: bool = False
    rig_options: dict[str, Any] = Field(default_factory=dict)


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("bicycle_hil", "bicycle-hil hardware-in-the-loop")
    g.addoption(
        "--hil-backend",
        choices=["native", "virtual", "serial"],
        default="native",
        help="back-end for hil_run (default native: the firmware built for the host)",
    )
    g.addoption(
        "--hil-mode",
        choices=["lockstep", "realtime"],
        default=None,
        help="loop mode (default lockstep; realtime for serial)",
    )
    g.addoption("--hil-port", default=None, help="serial port of the board (serial back-end)")
    g.addoption("--hil-firmware", default=None, help="firmware ELF for the virtual back-end")
    g.addoption(
        "--hil-keep-plots",
        action="store_true",
        default=False,
        help="write the paper-layout PNG/SVG plots of every run",
    )


def options_from_config(config: pytest.Config) -> HilOptions:
    """The validated options; a bad combination is a usage error naming the option."""
    backend = config.getoption("--hil-backend")
    mode = config.getoption("--hil-mode") or ("realtime" if backend == "serial" else "lockstep")
    port = config.getoption("--hil-port")
    if backend == "serial" and not port:
        raise pytest.UsageError("--hil-port: required with --hil-backend serial")
    if backend == "native" and mode != "lockstep":
        raise pytest.UsageError("--hil-mode: the native back-end runs lockstep only")
    if backend == "serial" and mode != "realtime":
        raise pytest.UsageError("--hil-mode: a real board runs on its own clock; use realtime")
    fw = config.getoption("--hil-firmware")
    return HilOptions(
        backend=backend,
        mode=mode,
        port=port,
        firmware=Path(fw) if fw else None,
        plots=bool(config.getoption("--hil-keep-plots")),
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "hil: a hardware-in-the-loop check (bicycle-hil)")
    if config.getoption("--hil-backend", default=None) is not None:
        # Fail at start-up, not in the first test that happens to use hil_run.
        options_from_config(config)


def pytest_report_header(config: pytest.Config) -> str | None:
    if config.getoption("--hil-backend", default=None) is None:
        return None
    o = options_from_config(config)
    port = f" port={o.port}" if o.port else ""
    return f"bicycle-hil: backend={o.backend} mode={o.mode}{port}"


def build_scenario(
    source: str | Path | Scenario,
    sets: Sequence[str] = (),
    **overrides: Any,
) -> Scenario:
    """A validated scenario from a built-in name, a file or a `Scenario`.

    `overrides`: keyword = field, `__` between levels (`initial__theta="2 deg"`), values
    as in the YAML (units allowed). `controller="pid"` switches the law, and like
    `hil run --controller` drops the scenario's parameters of the previous law.
    `sets`: `--set`-style `dotted.key=value` strings, applied after the keywords.
    """
    if isinstance(source, Scenario):
        data: dict[str, Any] = source.to_data()
        where = source.name
    else:
        path = resolve_source(source)
        raw = read_yaml(path)
        if not isinstance(raw, Mapping):
            raise ScenarioError(f"{path}: expected a mapping at the top level")
        data = copy.deepcopy(dict(raw))
        where = str(path)
    for key, value in overrides.items():
        parts = key.split("__")
        if parts == ["controller"] and isinstance(value, str):
            if value != data.get("controller", {}).get("name"):
                data["controller"] = {"name": value}
            continue
        set_path(data, parts, copy.deepcopy(value), ".".join(parts))
    if sets:
        data = apply_overrides(data, sets)
    return Scenario.from_data(data, source=f"{where} (hil_scenario)")


@pytest.fixture(scope="session")
def hil_options(pytestconfig: pytest.Config) -> HilOptions:
    """The back-end configuration of this session (`--hil-*` options)."""
    return options_from_config(pytestconfig)


@pytest.fixture(scope="session")
def hil_backend(hil_options: HilOptions) -> str:
    """`native`, `virtual` or `serial` (`--hil-backend`)."""
    return hil_options.backend


@pytest.fixture
def hil_scenario() -> Callable[..., Scenario]:
    """Factory: `hil_scenario("balance", duration="3 s", controller="pid")` → Scenario."""
    return build_scenario


@pytest.fixture
def hil_run(hil_options: HilOptions, tmp_path: Path) -> Callable[..., RunRecord]:
    """Factory: run a scenario on the session's back-end into `tmp_path/hil`.

    `hil_run(scenario_or_name, **kw)` → `RunRecord` (verdict, metrics, reasons, trace
    directory). Names are resolved like `hil_scenario`; `kw` go to
    `hil.runner.run_scenario` (e.g. `seed=`, `fault_injection=`, `on_rig=`).
    """
    from hil.runner import run_scenario

    out = tmp_path / "hil"

    def run(scenario: Scenario | str | Path, **kw: Any) -> RunRecord:
        sc = scenario if isinstance(scenario, Scenario) else build_scenario(scenario)
        args: dict[str, Any] = {
            "backend": hil_options.backend,
            "mode": hil_options.mode,
            "port": hil_options.port,
            "firmware": hil_options.firmware,
            "plots": hil_options.plots,
            "rig_options": dict(hil_options.rig_options) or None,
        }
        args.update(kw)
        return run_scenario(sc, out_dir=out, **args)

    return run


def failing_reasons(record: RunRecord) -> list[str]:
    """The reasons of the criteria that failed (for assertion messages)."""
    return [r.reason or r.name for r in record.verdict.results if r.status == "fail"]
