"""The solver settings' defaults are stated once per backend and agree: the C runtime's
``rh5_settings_default`` (used by the whole C solve, the MPC window and the exported
program) gives what ``rh5opt.solvers.BoxFDDP`` takes when a setting is not passed (that is
how the ``REG_MIN`` slip happened: two copies, one changed)."""

from __future__ import annotations

import ctypes
import inspect

import pytest

from rh5opt.runtime.library import compiler_present, load_library
from rh5opt.runtime.whole_solve import MAX_ALPHAS, _Settings
from rh5opt.solvers import DDP, BoxFDDP, FDDP
from rh5opt.solvers.ddp import DEFAULT_ALPHAS
from rh5opt.solvers.settings import LINE_SEARCHES

pytestmark = pytest.mark.skipif(not compiler_present(), reason="no C compiler here")


def _python_defaults() -> dict:
    found = {}
    for cls in (DDP, FDDP, BoxFDDP):  # the subclasses' own keyword defaults last
        for name, p in inspect.signature(cls.__init__).parameters.items():
            if p.default is not inspect.Parameter.empty and p.kind == p.KEYWORD_ONLY:
                found[name] = p.default
    found["th_stop"] = BoxFDDP.default_th_stop
    return found


def test_the_c_defaults_are_box_fddps():
    settings = _Settings()
    load_library().kernels.rh5_settings_default(ctypes.byref(settings))
    ours = _python_defaults()
    compared = 0
    for name, kind in _Settings._fields_:
        if name in ("n_alphas", "qp_n_alphas"):
            continue
        if name in ("alphas", "qp_alphas"):
            n = getattr(settings, name.replace("alphas", "n_alphas"))
            assert n <= MAX_ALPHAS
            assert list(getattr(settings, name)[:n]) == list(DEFAULT_ALPHAS), name
        elif name == "line_search":  # the C runtime's is the index of the Python name
            assert LINE_SEARCHES[getattr(settings, name)] == ours[name], name
        else:
            assert getattr(settings, name) == ours[name], name
        compared += 1
    assert compared == len(_Settings._fields_) - 2


def test_the_comparison_sees_a_changed_default(monkeypatch):
    monkeypatch.setattr(BoxFDDP, "default_th_stop", 1e-6)
    settings = _Settings()
    load_library().kernels.rh5_settings_default(ctypes.byref(settings))
    assert settings.th_stop != _python_defaults()["th_stop"]
