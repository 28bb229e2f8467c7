"""Controller names and per-law parameter names → firmware `ctl_set_param` indices.

The firmware is the one source of truth: `firmware/control/param_names.c` exports
`ctl_param_name(id, index)` and `controller.h`'s `ctl_name(id)`, and
`firmware/runtime/param_names.c` exports `rt_param_name(index)` — the runtime's own
measurement-stage settings (fusion, wheel speed, momentum management), common to every
law and sent the same way; this module reads them from the host build
`firmware/build/libbicycle_core.so` with ctypes, once.
`BICYCLE_CORE_LIB` points at another build of the library.
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_LIB = REPO_ROOT / "firmware" / "build" / "libbicycle_core.so"
CTL_COUNT = 5  # ctl_id_t in controller.h; checked against ctl_name() on load
TAU_MAX_INDEX = 200  # CTL_PARAM_TAU_MAX

# ribtc's "set" parameter: which of the paper's initial-value lists the network starts from.
RIBTC_INITIAL_VALUES: dict[str, int] = {"simulation": 0, "experimental": 1}


@dataclass(frozen=True, slots=True)
class ControllerInfo:
    id: int
    name: str
    params: dict[str, int]  # parameter name -> ctl_set_param index


def library_path() -> Path:
    return Path(os.environ.get("BICYCLE_CORE_LIB", str(DEFAULT_LIB)))


@lru_cache(maxsize=4)
def _load(path: str) -> dict[str, ControllerInfo]:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(
            f"{p} not found: build the host control core first (make -C firmware host)"
        )
    lib = ctypes.CDLL(str(p))
    try:
        pname = lib.ctl_param_name
    except AttributeError:
        raise RuntimeError(
            f"{p} has no ctl_param_name(): rebuild it (make -C firmware host)"
        ) from None
    pname.argtypes = [ctypes.c_int, ctypes.c_uint8]
    pname.restype = ctypes.c_char_p
    cname = lib.ctl_name
    cname.argtypes = [ctypes.c_int]
    cname.restype = ctypes.c_char_p
    try:
        rname = lib.rt_param_name
    except AttributeError:
        raise RuntimeError(
            f"{p} has no rt_param_name(): rebuild it (make -C firmware host)"
        ) from None
    rname.argtypes = [ctypes.c_uint8]
    rname.restype = ctypes.c_char_p
    common: dict[str, int] = {}  # the runtime's settings, common to every law
    for idx in range(256):
        raw = rname(idx)
        if raw is not None:
            common[raw.decode()] = idx
    out: dict[str, ControllerInfo] = {}
    for cid in range(CTL_COUNT):
        name = cname(cid).decode()
        if name == "?":
            raise RuntimeError(f"{p}: ctl_name({cid}) unknown; CTL_COUNT changed?")
        params: dict[str, int] = {}
        for idx in range(256):
            raw = pname(cid, idx)
            if raw is not None:
                pn = raw.decode()
                if pn in params:
                    raise RuntimeError(f"{p}: {name} names two indices {pn!r}")
                params[pn] = idx
        for pn, idx in common.items():
            if pn in params or idx in params.values():
                raise RuntimeError(f"{p}: {name} and the runtime both claim {pn!r}/#{idx}")
            params[pn] = idx
        out[name] = ControllerInfo(id=cid, name=name, params=params)
    if cname(CTL_COUNT).decode() != "?":
        raise RuntimeError(f"{p}: more than {CTL_COUNT} controllers; update CTL_COUNT")
    return out


def controllers() -> dict[str, ControllerInfo]:
    """Every control law by its firmware name, with its parameter table."""
    return _load(str(library_path()))


def controller_names() -> list[str]:
    """Names in firmware id order (pid, fuzzy, tsfuzzy, elman, ribtc)."""
    return [c.name for c in sorted(controllers().values(), key=lambda c: c.id)]


def controller(name: str) -> ControllerInfo:
    table = controllers()
    if name not in table:
        raise ValueError(f"controller {name!r} unknown; known: {controller_names()}")
    return table[name]


def param_index(controller_name: str, param: str) -> int:
    info = controller(controller_name)
    if param not in info.params:
        raise ValueError(
            f"controller {controller_name!r} has no parameter {param!r}; "
            f"known: {sorted(info.params)}"
        )
    return info.params[param]
