"""The parameter table comes from the firmware library, not a Python copy."""

import ctypes

import pytest

from hil import controllers as ctl


def test_names_in_firmware_id_order():
    assert ctl.controller_names() == ["pid", "fuzzy", "tsfuzzy", "elman", "ribtc"]


def test_indices_match_the_laws_set_param():
    # Spot checks against the switch statements in firmware/control/*.c.
    assert ctl.param_index("pid", "kd") == 2
    assert ctl.param_index("fuzzy", "out_2_2") == 18
    assert ctl.param_index("ribtc", "set") == 8
    for name in ctl.controller_names():
        assert ctl.param_index(name, "tau_max") == ctl.TAU_MAX_INDEX


RUNTIME_PARAM_FIRST = 210  # RT_PARAM_FIRST in firmware/runtime/estimator.h


def test_every_named_index_is_accepted_by_the_library():
    lib = ctypes.CDLL(str(ctl.library_path()))
    lib.ctl_sizeof.restype = ctypes.c_uint16
    lib.ctl_set_param.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_float]
    for info in ctl.controllers().values():
        for pname, idx in info.params.items():
            if idx >= RUNTIME_PARAM_FIRST:
                continue  # the runtime's own settings: tests/firmware/test_runtime_param_names.c
            buf = ctypes.create_string_buffer(lib.ctl_sizeof())
            lib.ctl_init(buf, info.id)
            # -1 = unknown index; -2 (value out of range) still proves the index exists.
            assert lib.ctl_set_param(buf, idx, 0.5) != -1, (info.name, pname)


def test_runtime_settings_are_named_for_every_law():
    for info in ctl.controllers().values():
        runtime = {n: i for n, i in info.params.items() if i >= RUNTIME_PARAM_FIRST}
        assert set(runtime) >= {"fuse_wc", "incl_tau", "mm_kp", "mm_ki", "bemf"}, info.name
        assert runtime == {n: i for n, i in ctl.controller("pid").params.items() if i >= 210}


def test_unknown_names_are_refused_with_the_known_list():
    with pytest.raises(ValueError, match="unknown; known"):
        ctl.controller("lqr")
    with pytest.raises(ValueError, match="no parameter 'ki'"):
        ctl.param_index("elman", "ki")


def test_missing_library_names_the_build_step(monkeypatch, tmp_path):
    monkeypatch.setenv("BICYCLE_CORE_LIB", str(tmp_path / "nope.so"))
    with pytest.raises(FileNotFoundError, match="make -C firmware host"):
        ctl.controllers()
