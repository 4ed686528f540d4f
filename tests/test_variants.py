"""Variant selection: LLVM when it loads, else scalar with a warning; explicit requests fail clearly."""

import pytest

from marsopnav.renderer import variants


def test_auto_prefers_llvm_when_usable(monkeypatch):
    monkeypatch.setattr(variants, "llvm_status", lambda: (True, ""))
    assert variants.resolve_variant("auto") == "llvm_ad_spectral"


def test_auto_falls_back_to_scalar_with_a_warning(monkeypatch):
    monkeypatch.setattr(
        variants, "llvm_status", lambda: (False, "Dr.Jit loaded LLVM 14.0.6, but Mitsuba needs LLVM 17 or newer")
    )
    variants._warn_fallback.cache_clear()
    with pytest.warns(RuntimeWarning, match="scalar_spectral.*libllvm19"):
        assert variants.resolve_variant("auto") == "scalar_spectral"


def test_explicit_llvm_without_llvm_is_an_error(monkeypatch):
    monkeypatch.setattr(variants, "llvm_status", lambda: (False, "Dr.Jit found no libLLVM"))
    with pytest.raises(variants.VariantUnavailable, match="apt-get install libllvm19"):
        variants.resolve_variant("llvm_ad_spectral")


def test_cuda_only_when_asked_and_present(monkeypatch):
    monkeypatch.setattr(variants, "cuda_status", lambda: (False, "no CUDA GPU found"))
    with pytest.raises(variants.VariantUnavailable, match="no CUDA GPU"):
        variants.resolve_variant("cuda_ad_spectral")
    monkeypatch.setattr(variants, "llvm_status", lambda: (True, ""))
    assert variants.resolve_variant("auto") == "llvm_ad_spectral"  # auto never picks CUDA


def test_unknown_variant():
    with pytest.raises(variants.VariantUnavailable, match="expected one of"):
        variants.resolve_variant("rgb")
