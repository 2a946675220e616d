"""The generated-code cache: threads share one complete module, and code printed
under other printer switches is cached under another name."""

from __future__ import annotations

import sys
import threading
import types

import pytest

from pipeline.models import codecache, get_model


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PIPELINE_CACHE_DIR", str(tmp_path))
    codecache.cache_root.cache_clear()
    yield tmp_path
    codecache.cache_root.cache_clear()


#: A module the probe imports to say it has started running.
SIGNAL_MODULE = "codecache_race_signal"


def test_a_second_thread_never_gets_a_half_executed_module(private_cache, monkeypatch):
    """The first thread's module is in sys.modules while it still runs (numba needs it
    there by name); a second thread asking for it then must wait for the end, not
    take the module without its names."""
    started = threading.Event()
    signal = types.ModuleType(SIGNAL_MODULE)
    signal.started = started
    monkeypatch.setitem(sys.modules, SIGNAL_MODULE, signal)

    def source() -> str:
        # The module announces that it runs, then takes its time before VALUE exists.
        return f"import time\nimport {SIGNAL_MODULE}\n{SIGNAL_MODULE}.started.set()\ntime.sleep(0.3)\nVALUE = 42\n"

    values, errors = [], []

    def first() -> None:
        values.append(codecache.generated_module("race-probe", source).VALUE)

    def second() -> None:
        started.wait(5)
        try:
            values.append(codecache.generated_module("race-probe", source).VALUE)
        except AttributeError as error:  # the half-executed module
            errors.append(error)

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(10)
    assert errors == [] and values == [42, 42]


def test_printer_switches_enter_the_code_digest(monkeypatch):
    """A process that changes a printer switch (the tests, the bench) gets its code
    under another cache name than the default's."""
    from pipeline.models import codegen
    from pipeline.models.model import PRINTER_SETTINGS

    model = get_model("chain", "exact", 3)
    default = model.code_digest
    for name in PRINTER_SETTINGS:
        value = getattr(codegen, name)
        monkeypatch.setattr(codegen, name, (not value) if isinstance(value, bool) else (2 if value is None else None))
        assert model.code_digest != default, name
        monkeypatch.setattr(codegen, name, value)
        assert model.code_digest == default
