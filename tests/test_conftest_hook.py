"""The suite's own guard: an installed package whose import fails must fail the run, not
skip its tests (conftest.strict_importorskip replaces pytest.importorskip)."""

import pytest

import conftest


def test_importorskip_is_strict():
    assert pytest.importorskip is conftest.strict_importorskip


def test_missing_package_still_skips():
    with pytest.raises(pytest.skip.Exception):
        pytest.importorskip("no_such_package_mi_hypertex")


def test_installed_but_broken_package_fails(monkeypatch):
    monkeypatch.setattr(conftest, "_installed", lambda name: ["pretend-dist"])
    monkeypatch.delenv("MI_HYPERTEX_ALLOW_SKIP", raising=False)
    with pytest.raises(ImportError):
        pytest.importorskip("no_such_package_mi_hypertex")


def test_installed_package_imports():
    np = pytest.importorskip("numpy")
    assert np.__name__ == "numpy"
    with pytest.raises(pytest.fail.Exception, match="need >= 999"):
        pytest.importorskip("numpy", minversion="999")
