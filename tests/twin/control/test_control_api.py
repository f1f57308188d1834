"""Interface policing for the control blocks (python-control style)."""

from __future__ import annotations

import inspect

import pytest

import twin.control as tc
from twin.errors import TwinError

BLOCKS = [tc.VelocityPID, tc.RelayTuner, tc.SelfTuningPID, tc.CascadeVPD, tc.CompressorGuard,
          tc.Interlock, tc.Failsafe, tc.FOPDT]


@pytest.mark.parametrize("cls", BLOCKS, ids=lambda c: c.__name__)
def test_block_declares_named_io_and_documents_every_parameter(cls) -> None:
    assert isinstance(cls.inputs, tuple) and cls.inputs
    assert isinstance(cls.outputs, tuple) and cls.outputs
    assert callable(cls.step)
    doc = inspect.getdoc(cls) or ""
    params = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    for p in params:
        assert p in doc, f"{cls.__name__}: parameter {p!r} not documented"


@pytest.mark.parametrize("name", tc.__all__)
def test_public_functions_keyword_only_beyond_two_positional(name: str) -> None:
    obj = getattr(tc, name)
    if not inspect.isfunction(obj):
        return
    sig = inspect.signature(obj)
    positional = [p for p in sig.parameters.values()
                  if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    assert len(positional) <= 2, f"{name}: {len(positional)} positional parameters"
    assert obj.__doc__


def test_unknown_keyword_rejected() -> None:
    with pytest.raises(TypeError):
        tc.CompressorGuard(min_run=300.0)  # type: ignore[call-arg]


def test_errors_subclass_twin_error() -> None:
    assert issubclass(tc.InfeasibleVPDError, TwinError)
    assert issubclass(tc.InfeasibleVPDError, ValueError)
    assert issubclass(tc.TuningError, TwinError) and issubclass(tc.TuningError, RuntimeError)
